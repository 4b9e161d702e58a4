//! Schemathesis (PyPI) fuzzes the real server from its own /openapi.json: no request may get a
//! 5xx, and responses must match the documented status codes, content types and schemas.
//! (`positive_data_acceptance` is left out: the schema cannot say that a state needs obs_dim
//! finite numbers, so schema-valid inputs can rightly get 400.)

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

struct Kill(Child);

impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The managed venv (created or completed by the setup script, which prints its path).
fn venv() -> PathBuf {
    let out = Command::new(workspace().join("scripts/setup-venv.sh"))
        .arg("--test")
        .output()
        .expect("running scripts/setup-venv.sh");
    assert!(out.status.success(), "setup-venv.sh failed: {}", String::from_utf8_lossy(&out.stderr));
    PathBuf::from(String::from_utf8(out.stdout).unwrap().trim())
}

#[test]
fn schemathesis_finds_no_server_errors() {
    let schemathesis = venv().join("bin/schemathesis");
    assert!(schemathesis.exists(), "{} missing: run `make setup-test`", schemathesis.display());
    let dir = tempfile::tempdir().unwrap();
    for f in ["pendulum-protosac-seed0", "pendulum-sac-seed0"] {
        std::fs::copy(
            workspace().join(format!("tests/fixtures/models/{f}.safetensors")),
            dir.path().join(format!("{f}.safetensors")),
        )
        .unwrap();
    }
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let server = Command::new(env!("CARGO_BIN_EXE_protosac-serve"))
        .args(["--models", dir.path().to_str().unwrap(), "--addr", &format!("127.0.0.1:{port}")])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let _server = Kill(server);
    let base = format!("http://127.0.0.1:{port}");
    let t = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(t.elapsed() < Duration::from_secs(20), "server did not start");
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = Command::new(&schemathesis)
        .args([
            "run",
            &format!("{base}/openapi.json"),
            "--checks",
            "all",
            "--exclude-checks",
            "positive_data_acceptance",
        ])
        .args(["--max-examples", "10", "--seed", "1", "--generation-deterministic", "--no-color"])
        .env("SCHEMATHESIS_HOOKS", "")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "schemathesis failed:\n{text}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("passed") && !text.contains("failed"), "{text}");
}
