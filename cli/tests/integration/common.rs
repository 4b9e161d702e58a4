//! Helpers shared by the `protosac` binary's integration tests: running the binary, the
//! workspace's fixtures and scripts, the managed venv, one HTTP client (ureq), and a real
//! `protosac-serve` that binds `127.0.0.1:0` and says in its log which port it got.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output};
use std::time::{Duration, Instant};

/// The workspace root (fixtures, scripts and browser checks live there).
pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A checkpoint of tests/fixtures/models.
pub fn fixture_model(file: &str) -> PathBuf {
    repo().join("tests/fixtures/models").join(file)
}

/// A file of scripts/.
pub fn script(file: &str) -> PathBuf {
    repo().join("scripts").join(file)
}

/// The managed venv (`make setup-test` provisions it; tests only read it).
pub fn venv() -> PathBuf {
    inspector_core::envs::bridge::venv_dir()
}

/// A program of the venv; `CI` keeps the rerun CLI's usage analytics off.
pub fn venv_command(program: &str) -> Command {
    let path = venv().join("bin").join(program);
    assert!(path.exists(), "{} is missing: run `make setup-test`", path.display());
    let mut c = Command::new(path);
    c.env("CI", "1");
    c
}

/// The `protosac` binary under test.
pub fn protosac_command() -> Command {
    Command::new(env!("CARGO_BIN_EXE_protosac"))
}

pub fn protosac(args: &[&str]) -> Output {
    protosac_command().args(args).output().expect("run protosac")
}

/// Runs a command that must succeed; returns its stdout.
pub fn ok(args: &[&str]) -> String {
    succeeded(args).0
}

/// Runs a command that must succeed; returns its stdout followed by its stderr.
pub fn ok_with_stderr(args: &[&str]) -> String {
    let (stdout, stderr) = succeeded(args);
    stdout + &stderr
}

fn succeeded(args: &[&str]) -> (String, String) {
    let out = protosac(args);
    let (stdout, stderr) =
        (String::from_utf8(out.stdout).unwrap(), String::from_utf8_lossy(&out.stderr).into_owned());
    assert!(out.status.success(), "protosac {args:?} failed:\n{stdout}\n{stderr}");
    (stdout, stderr)
}

/// Runs a command that must fail; returns its stderr, which must be one `error:` line.
pub fn fails(args: &[&str]) -> String {
    let out = protosac(args);
    assert!(!out.status.success(), "protosac {args:?} should fail");
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.starts_with("error"), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "one clear line expected, got: {err}");
    err
}

pub fn read_json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())))
        .unwrap()
}

/// Element-wise |a − b| ≤ tol, lengths equal.
pub fn close(a: &[f32], b: &[f32], tol: f32, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (k, (x, y)) in a.iter().zip(b).enumerate() {
        assert!((x - y).abs() <= tol, "{what}[{k}]: {x} vs {y}");
    }
}

/// Waits for `done` with a generous deadline (2 shared cores: never a fixed sleep).
pub fn wait_until(what: &str, deadline: Duration, mut done: impl FnMut() -> bool) {
    let t = Instant::now();
    while !done() {
        assert!(t.elapsed() < deadline, "{what}: not within {deadline:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A child process, killed when dropped.
pub struct Kill(pub Child);

impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Kill {
    /// Waits for the process to exit on its own, failing after `deadline`.
    pub fn wait_exit(&mut self, what: &str, deadline: Duration) -> ExitStatus {
        crate::serve_process::wait_exit(&mut self.0, what, deadline)
    }
}

/// One HTTP client for every test: statuses are values, not errors.
pub fn http() -> ureq::Agent {
    ureq::Agent::config_builder().http_status_as_error(false).build().into()
}

/// GET `url`: (status, body); (0, "") when the server cannot be reached.
pub fn get(url: &str) -> (u16, String) {
    match http().get(url).call() {
        Ok(mut r) => (r.status().as_u16(), r.body_mut().read_to_string().unwrap_or_default()),
        Err(_) => (0, String::new()),
    }
}

/// POST a JSON body to `url`: (status, body).
pub fn post_json(url: &str, body: &str) -> (u16, String) {
    let mut r = http()
        .post(url)
        .header("content-type", "application/json")
        .send(body.as_bytes())
        .unwrap_or_else(|e| panic!("POST {url}: {e}"));
    (r.status().as_u16(), r.body_mut().read_to_string().unwrap_or_default())
}

/// GET `url`, which must answer 200 with JSON.
pub fn get_json(url: &str) -> serde_json::Value {
    let (status, body) = get(url);
    assert_eq!(status, 200, "GET {url}: {body}");
    serde_json::from_str(&body).unwrap()
}

/// A real `protosac-serve` (the shared [`crate::serve_process::ServeProcess`]).
pub use crate::serve_process::ServeProcess as Server;

/// Starts `protosac-serve` (built beside `protosac`) on `models` with `extra` options and
/// returns once `/readyz` answers 200.
pub fn start_server(models: &Path, extra: &[&str]) -> Server {
    let bin = Path::new(env!("CARGO_BIN_EXE_protosac")).with_file_name("protosac-serve");
    assert!(
        bin.is_file(),
        "{} is missing: `cargo build --release` (and `make test`) build it",
        bin.display()
    );
    let mut cmd = Command::new(&bin);
    cmd.args(["--models", models.to_str().unwrap(), "--addr", "127.0.0.1:0"]).args(extra);
    let mut server = Server::spawn(cmd);
    server.wait_ready(|url| Some(get(url).0).filter(|&s| s != 0));
    server
}
