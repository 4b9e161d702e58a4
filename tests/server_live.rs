//! The real server process: a run that is still training shows up live (new checkpoints are
//! loaded while serving, versions increase), and SIGTERM shuts it down gracefully.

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

fn server_bin() -> PathBuf {
    let p = Path::new(env!("CARGO_BIN_EXE_protosac")).with_file_name("protosac-serve");
    assert!(p.exists(), "{} is missing: `cargo build --release` builds it", p.display());
    p
}

fn get(url: &str) -> (u16, String) {
    let agent: ureq::Agent = ureq::Agent::config_builder().http_status_as_error(false).build().into();
    match agent.get(url).call() {
        Ok(mut r) => (r.status().as_u16(), r.body_mut().read_to_string().unwrap_or_default()),
        Err(_) => (0, String::new()),
    }
}

#[test]
fn training_run_shows_up_live_and_sigterm_drains() {
    let dir = tempfile::tempdir().unwrap();
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let base = format!("http://127.0.0.1:{port}");
    let stderr_path = dir.path().join("server.log");
    let models = dir.path().join("models");
    std::fs::create_dir_all(&models).unwrap();
    let server = Command::new(server_bin())
        .args([
            "--models",
            models.to_str().unwrap(),
            "--addr",
            &format!("127.0.0.1:{port}"),
            "--poll-ms",
            "100",
        ])
        .stderr(std::fs::File::create(&stderr_path).unwrap())
        .spawn()
        .unwrap();
    let mut server = Kill(server);
    let deadline = Instant::now() + Duration::from_secs(20);
    while get(&format!("{base}/readyz")).0 != 200 {
        assert!(Instant::now() < deadline, "server not ready");
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!(get(&format!("{base}/api/models")).1, "[]");

    let run = models.join("live");
    let mut train = Command::new(env!("CARGO_BIN_EXE_protosac"))
        .args(["train", "--algo", "protosac", "--env", "Pendulum-v1", "--steps", "1200", "--seed", "1"])
        .args([
            "--out",
            run.to_str().unwrap(),
            "--checkpoint-every",
            "200",
            "--eval-episodes",
            "0",
            "--record",
            "none",
        ])
        .args(["--prototypes", "6", "--hp", "learning_starts=100", "--hp", "batch_size=32"])
        .args(["--hp", "policy_kwargs=dict(net_arch=[32, 32])"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Watch the model while the run trains: (version, step) of `live:agent` as served.
    let mut seen: Vec<(u64, u64)> = Vec::new();
    let status = loop {
        let (code, body) = get(&format!("{base}/api/models/live:agent"));
        if code == 200 {
            let v: serde_json::Value = serde_json::from_str(&body).unwrap();
            let vs = (v["version"].as_u64().unwrap(), v["step"].as_u64().unwrap());
            if seen.last() != Some(&vs) {
                seen.push(vs);
            }
        }
        if let Some(status) = train.try_wait().unwrap() {
            break status;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(status.success(), "training failed");
    std::thread::sleep(Duration::from_millis(400)); // one more poll of the directory
    let (_, body) = get(&format!("{base}/api/models/live:agent"));
    let last: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert_eq!(last["step"], 1200, "the final checkpoint is served");
    assert!(
        seen.iter().any(|&(_, step)| step < 1200),
        "a checkpoint written while the run was still training was served: {seen:?}"
    );
    assert!(
        seen.windows(2).all(|w| w[1].0 > w[0].0 && w[1].1 > w[0].1),
        "versions and steps increase: {seen:?}"
    );
    let (code, models_list) = get(&format!("{base}/api/models"));
    assert_eq!(code, 200);
    for id in ["live:agent", "live:checkpoints:step_200", "live:checkpoints:step_1200"] {
        assert!(models_list.contains(&format!("\"{id}\"")), "{id} missing from {models_list}");
    }
    let (code, e) = get(&format!("{base}/explain?state=1,0,0&model=live:agent"));
    assert_eq!(code, 200, "{e}");
    assert!(e.contains("\"n_prototypes\":6"), "{e}");

    // SIGTERM: the server stops accepting, finishes, exits 0.
    let t = Instant::now();
    let ok = Command::new("kill").args(["-TERM", &server.0.id().to_string()]).status().unwrap().success();
    assert!(ok);
    let code = loop {
        if let Some(s) = server.0.try_wait().unwrap() {
            break s;
        }
        assert!(t.elapsed() < Duration::from_secs(10), "the server did not exit within 10 s of SIGTERM");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(code.success(), "exit status {code}");
    let log = std::fs::read_to_string(&stderr_path).unwrap();
    assert!(log.contains("shutting down"), "{log}");
}
