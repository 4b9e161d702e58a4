//! Helpers shared by the server's integration tests: the workspace's fixtures, the managed venv
//! (read only), one HTTP client (ureq), a lock for the process-heavy
//! tests, and a real `protosac-serve` that binds `127.0.0.1:0` and says in its log which port
//! it got (so no port number is ever guessed and reused).

use crate::serve_process::ServeProcess;
use std::path::PathBuf;
use std::process::Command;
use std::sync::{Mutex, MutexGuard};
use std::time::Duration;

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
    let venv = inspector_envs::bridge::venv_dir();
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
    process: ServeProcess,
    /// `http://127.0.0.1:PORT`
    pub url: String,
    _models: tempfile::TempDir,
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
        Server::on_dir(token, models)
    }

    /// A server on the directory `models` (kept until the server is dropped), ready when this
    /// returns.
    pub fn on_dir(token: Option<&str>, models: tempfile::TempDir) -> Server {
        let args: Vec<String> = token.map(|t| vec!["--token".to_string(), t.to_string()]).unwrap_or_default();
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        Server::launch(Launch { models, args: &args, token, ..Default::default() })
    }

    /// A server as `how` says, ready (`/readyz` 200, asked with `how.token`) when this returns.
    pub fn launch(how: Launch<'_>) -> Server {
        let bin = env!("CARGO_BIN_EXE_protosac-serve");
        let mut cmd = match how.fd_limit {
            // The shell lowers the descriptor limit, then becomes the server (same pid).
            Some(n) => {
                let mut c = Command::new("sh");
                c.arg("-c").arg(format!("ulimit -n {n} && exec \"$0\" \"$@\"")).arg(bin);
                c
            }
            None => Command::new(bin),
        };
        cmd.arg("--models").arg(how.models.path()).args(["--addr", "127.0.0.1:0", "--poll-ms", "500"]);
        cmd.env_remove("PROTOSAC_TOKEN");
        cmd.args(how.args);
        for (k, v) in how.env {
            cmd.env(k, v);
        }
        let mut process = ServeProcess::spawn(cmd);
        let token = how.token.map(String::from);
        process.wait_ready(|url| {
            let mut req = http().get(url);
            if let Some(t) = &token {
                req = req.header("authorization", format!("Bearer {t}"));
            }
            req.call().ok().map(|r| r.status().as_u16())
        });
        Server { url: process.url.clone(), process, _models: how.models }
    }

    /// The process (to signal it, or wait for it to exit).
    pub fn process(&mut self) -> &mut ServeProcess {
        &mut self.process
    }

    /// What the server wrote to stderr so far.
    pub fn log(&self) -> String {
        self.process.log()
    }
}

/// How [`Server::launch`] starts a server.
pub struct Launch<'a> {
    pub models: tempfile::TempDir,
    /// Options after `--models DIR --addr 127.0.0.1:0 --poll-ms 500`.
    pub args: &'a [&'a str],
    /// Environment variables to set (PROTOSAC_TOKEN is removed unless set here).
    pub env: &'a [(&'a str, &'a str)],
    /// The token `/readyz` is asked with while waiting for readiness.
    pub token: Option<&'a str>,
    /// `ulimit -n` for the server.
    pub fd_limit: Option<u32>,
}

impl Default for Launch<'_> {
    fn default() -> Self {
        Launch {
            models: tempfile::tempdir().expect("tempdir"),
            args: &[],
            env: &[],
            token: None,
            fd_limit: None,
        }
    }
}

/// A models directory holding copies of the fixture checkpoints of [`MODELS`].
pub fn fixture_dir() -> tempfile::TempDir {
    let models = tempfile::tempdir().expect("tempdir");
    for m in MODELS {
        std::fs::copy(
            fixtures().join(format!("{m}.safetensors")),
            models.path().join(format!("{m}.safetensors")),
        )
        .expect("copy a fixture");
    }
    models
}
