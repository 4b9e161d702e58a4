//! The dashboard in a real browser: starts the real `protosac-serve` binary on the two fixture
//! checkpoints (once without a token, once with `--token`), then runs
//! `node tests/browser/dashboard.mjs`, which drives Debian's chromium through playwright-core
//! (model picker → gallery → explorer → pruning → fidelity, and the token flow).
//!
//! Needs node, /usr/bin/chromium and tests/browser/node_modules/playwright-core, which
//! `make setup-test` (scripts/setup-browser.sh) installs; without them this test fails and says
//! so: it never skips.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

const MODELS: [&str; 2] = ["pendulum-protosac-seed0", "pendulum-sac-seed0"];
const CHROMIUM: &str = "/usr/bin/chromium";
const TOKEN: &str = "dashboard-test-token";
/// The browser script stops itself after 120 s; this is the outer bound.
const NODE_TIMEOUT: Duration = Duration::from_secs(150);

fn workspace() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A running server; killed when dropped, also when the test panics.
struct Server {
    child: Child,
    url: String,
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
    fn start(token: Option<&str>) -> Server {
        let files: Vec<PathBuf> = MODELS
            .iter()
            .map(|m| workspace().join("tests/fixtures/models").join(format!("{m}.safetensors")))
            .collect();
        Server::serving(token, &files)
    }

    /// A server on copies of `files` (named by their file names).
    fn serving(token: Option<&str>, files: &[PathBuf]) -> Server {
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
        {
            let log = log.clone();
            // Keeps draining stderr for the server's lifetime, so it never blocks on a full pipe.
            std::thread::spawn(move || {
                for line in BufReader::new(stderr).lines() {
                    let Ok(line) = line else { break };
                    if let Some(url) = served_url(&line) {
                        let _ = tx.send(url);
                    }
                    log.lock().unwrap().push_str(&line);
                    log.lock().unwrap().push('\n');
                }
            });
        }
        let mut server = Server { child, url: String::new(), log, _models: models };
        match rx.recv_timeout(Duration::from_secs(30)) {
            Ok(url) => server.url = url,
            Err(_) => panic!("protosac-serve did not print its address in 30 s; stderr:\n{}", server.log()),
        }
        server.wait_ready();
        server
    }

    fn log(&self) -> String {
        self.log.lock().unwrap().clone()
    }

    fn wait_ready(&mut self) {
        let addr = self.url.trim_start_matches("http://").to_string();
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            if let Ok(Some(status)) = self.child.try_wait() {
                panic!("protosac-serve exited ({status}) before it was ready; stderr:\n{}", self.log());
            }
            if http_status(&addr, "/readyz") == Some(200) {
                return;
            }
            assert!(
                Instant::now() < deadline,
                "{} never answered /readyz with 200; stderr:\n{}",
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

/// The status code of `GET path` (plain HTTP/1.1 over std, so the test needs no HTTP client).
fn http_status(addr: &str, path: &str) -> Option<u16> {
    let mut s = TcpStream::connect(addr).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(2))).ok()?;
    write!(s, "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").ok()?;
    let mut head = [0u8; 12];
    s.read_exact(&mut head).ok()?;
    std::str::from_utf8(&head[9..12]).ok()?.parse().ok()
}

/// Fails (never skips) with the way to install what the browser test needs.
fn require_browser_tools(root: &Path) {
    const FIX: &str =
        "run `make setup-test` (scripts/setup-browser.sh installs chromium and playwright-core)";
    match Command::new("node").arg("--version").output() {
        Ok(o) if o.status.success() => {}
        Ok(o) => panic!("`node --version` failed ({}); the dashboard test needs Node.js: {FIX}", o.status),
        Err(e) => {
            panic!("node is not installed or not on PATH ({e}); the dashboard test needs Node.js: {FIX}")
        }
    }
    assert!(Path::new(CHROMIUM).exists(), "{CHROMIUM} is missing; the dashboard test needs it: {FIX}");
    assert!(
        root.join("tests/browser/node_modules/playwright-core/package.json").exists(),
        "tests/browser/node_modules/playwright-core is missing: {FIX}"
    );
}

/// Runs `node script args…` to completion (or kills it after `NODE_TIMEOUT`): (success,
/// stdout + stderr).
fn run_node(root: &Path, script: &str, args: &[&str]) -> (bool, String) {
    let mut child = Command::new("node")
        .arg(script)
        .args(args)
        .current_dir(root)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start node");
    let drain = |mut r: Box<dyn Read + Send>| {
        std::thread::spawn(move || {
            let mut s = String::new();
            let _ = r.read_to_string(&mut s);
            s
        })
    };
    let out = drain(Box::new(child.stdout.take().expect("stdout")));
    let err = drain(Box::new(child.stderr.take().expect("stderr")));
    let deadline = Instant::now() + NODE_TIMEOUT;
    let status = loop {
        if let Some(st) = child.try_wait().expect("wait for node") {
            break Some(st);
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let text = format!("{}{}", out.join().unwrap_or_default(), err.join().unwrap_or_default());
    match status {
        Some(st) => (st.success(), text),
        None => (false, format!("{text}\n(node was killed after {} s)", NODE_TIMEOUT.as_secs())),
    }
}

#[test]
fn dashboard_in_chromium() {
    let root = workspace();
    require_browser_tools(&root);
    let open = Server::start(None);
    let guarded = Server::start(Some(TOKEN));
    let out_dir = tempfile::Builder::new().prefix("protosac-dashboard-").tempdir().expect("tempdir").keep();
    let out_arg = out_dir.to_string_lossy().to_string();
    let (ok, output) = run_node(
        &root,
        "tests/browser/dashboard.mjs",
        &[open.url.as_str(), "--auth-url", guarded.url.as_str(), "--token", TOKEN, "--out", out_arg.as_str()],
    );
    println!("{output}");
    assert!(
        ok,
        "the browser test failed:\n{output}\n--- server (no token) stderr:\n{}\n--- server (--token) stderr:\n{}",
        open.log(),
        guarded.log()
    );
    assert!(output.contains("PASS: dashboard"), "node exited 0 without PASS:\n{output}");
}

/// The dashboard on a Shared-PW-Net (eq. 9) and a gSDE ProtoSAC. The fixtures were made with
/// `protosac distill --teacher tests/fixtures/models/pendulum-sac-seed0.safetensors --states 2000
/// --epochs 10 --prototypes 5 --hp head_epochs=5 --hp latent_dim=6` and `protosac train --env
/// MountainCarContinuous-v0 --algo protosac --steps 400 --hp batch_size=64 --hp
/// warmup_updates=50 --hp n_prototypes=6 --hp latent_dim=8 --hp encoder_arch=[32] --hp
/// "policy_kwargs=dict(net_arch=[32, 32])"`.
#[test]
fn shared_pw_net_and_gsde_models_in_chromium() {
    let root = workspace();
    require_browser_tools(&root);
    let heads = root.join("tests/fixtures/heads");
    let server = Server::serving(
        None,
        &[
            heads.join("pendulum-shared_pw_net.safetensors"),
            heads.join("mountaincar-protosac-gsde.safetensors"),
        ],
    );
    let (ok, output) = run_node(
        &root,
        "tests/browser/prototype_heads.mjs",
        &[server.url.as_str(), "pendulum-shared_pw_net", "mountaincar-protosac-gsde"],
    );
    println!("{output}");
    assert!(ok && output.contains("PASS: prototype heads"), "{output}\n--- server stderr:\n{}", server.log());
}
