//! Helpers shared by the server's integration tests: the workspace's fixtures, the managed venv
//! (read only), one HTTP client (ureq), a lock for the process-heavy
//! tests, and a real `protosac-serve` that binds `127.0.0.1:0` and says in its log which port
//! it got (so no port number is ever guessed and reused).

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::{mpsc, Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// The two checkpoints of tests/fixtures/models most tests serve.
pub const MODELS: [&str; 2] = ["pendulum-protosac-seed0", "pendulum-sac-seed0"];

/// The workspace root (fixtures, scripts and browser checks live there).
pub fn workspace() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// tests/fixtures/models.
pub fn fixtures() -> PathBuf {
    workspace().join("tests/fixtures/models")
}

/// The managed venv that `make setup-test` provisions (scripts/setup-venv.sh picks the same
/// path). Tests only read it: a missing venv fails the test with the command that makes it.
pub fn venv() -> PathBuf {
    let venv = std::env::var_os("PROTOSAC_VENV").map(PathBuf::from).unwrap_or_else(|| {
        PathBuf::from(std::env::var_os("HOME").expect("HOME is set")).join(".cache/protosac/torch-2.13.0")
    });
    assert!(
        venv.join("bin/python").exists(),
        "the venv {} is missing: run `make setup-test`",
        venv.display()
    );
    venv
}

/// A program of the venv, which must be installed there.
pub fn venv_program(name: &str) -> PathBuf {
    let p = venv().join("bin").join(name);
    assert!(p.exists(), "{} is missing: run `make setup-test`", p.display());
    p
}

/// Serialises the tests that start browsers or fuzzers next to servers: they all run in this
/// one binary, and two at a time on 2 shared cores starve each other's deadlines.
pub fn heavy() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// One HTTP client for every test: statuses are values, not errors.
pub fn http() -> ureq::Agent {
    ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(30)))
        .build()
        .into()
}

/// The status of `GET url`, or None when the server cannot be reached.
pub fn get_status(url: &str) -> Option<u16> {
    http().get(url).call().ok().map(|r| r.status().as_u16())
}

/// A running `protosac-serve` on copies of some checkpoints; killed when dropped, also when
/// the test panics.
pub struct Server {
    child: Child,
    /// `http://127.0.0.1:PORT`
    pub url: String,
    log: Arc<Mutex<String>>,
    _models: tempfile::TempDir,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Server {
    /// A server on the two fixture models of [`MODELS`].
    pub fn start(token: Option<&str>) -> Server {
        let files: Vec<PathBuf> =
            MODELS.iter().map(|m| fixtures().join(format!("{m}.safetensors"))).collect();
        Server::serving(token, &files)
    }

    /// A server on copies of `files` (named by their file names), ready (`/readyz` 200) when
    /// this returns.
    pub fn serving(token: Option<&str>, files: &[PathBuf]) -> Server {
        let models = tempfile::tempdir().expect("tempdir");
        for f in files {
            let name = f.file_name().expect("a file name");
            std::fs::copy(f, models.path().join(name))
                .unwrap_or_else(|e| panic!("copy {}: {e}", f.display()));
        }
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_protosac-serve"));
        cmd.arg("--models").arg(models.path()).args(["--addr", "127.0.0.1:0", "--poll-ms", "500"]);
        cmd.env_remove("PROTOSAC_TOKEN");
        if let Some(t) = token {
            cmd.args(["--token", t]);
        }
        let mut child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start protosac-serve");
        let stderr = child.stderr.take().expect("stderr");
        let log = Arc::new(Mutex::new(String::new()));
        let (tx, rx) = mpsc::channel();
        let sink = log.clone();
        // Keeps draining stderr for the server's lifetime, so it never blocks on a full pipe.
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if let Some(url) = served_url(&line) {
                    let _ = tx.send(url);
                }
                let mut log = sink.lock().unwrap_or_else(|p| p.into_inner());
                log.push_str(&line);
                log.push('\n');
            }
        });
        let mut server = Server { child, url: String::new(), log, _models: models };
        match rx.recv_timeout(Duration::from_secs(120)) {
            Ok(url) => server.url = url,
            Err(_) => panic!("protosac-serve did not print its address in 120 s; stderr:\n{}", server.log()),
        }
        server.wait_ready();
        server
    }

    /// What the server wrote to stderr so far.
    pub fn log(&self) -> String {
        self.log.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    fn wait_ready(&mut self) {
        let deadline = Instant::now() + Duration::from_secs(120);
        let readyz = format!("{}/readyz", self.url);
        loop {
            if let Ok(Some(status)) = self.child.try_wait() {
                panic!("protosac-serve exited ({status}) before it was ready; stderr:\n{}", self.log());
            }
            if get_status(&readyz) == Some(200) {
                return;
            }
            assert!(
                Instant::now() < deadline,
                "{} never answered /readyz with 200 in 120 s; stderr:\n{}",
                self.url,
                self.log()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

/// `serving 2 model(s) from DIR on http://127.0.0.1:PORT/ (…)` → `http://127.0.0.1:PORT`.
fn served_url(line: &str) -> Option<String> {
    let rest = &line[line.find(" on http://")? + 4..];
    let end = rest.find(' ').unwrap_or(rest.len());
    Some(rest[..end].trim_end_matches('/').to_string())
}
