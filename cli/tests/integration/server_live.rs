//! The real server process: a run that is still training shows up live (new checkpoints are
//! loaded while serving, versions increase), and SIGTERM shuts it down gracefully.

use crate::common::{get, protosac_command, start_server, wait_until};
use std::process::{Command, Stdio};
use std::time::Duration;

#[test]
fn training_run_shows_up_live_and_sigterm_drains() {
    let dir = tempfile::tempdir().unwrap();
    let models = dir.path().join("models");
    std::fs::create_dir_all(&models).unwrap();
    let mut server = start_server(&models, &["--poll-ms", "100"]);
    let base = server.url.clone();
    assert_eq!(get(&format!("{base}/api/models")).1, "[]");

    let run = models.join("live");
    let mut train = protosac_command()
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
    // The final checkpoint is served once the watcher has polled the directory again.
    wait_until("the final checkpoint (step 1200) served", Duration::from_secs(60), || {
        let (_, body) = get(&format!("{base}/api/models/live:agent"));
        serde_json::from_str::<serde_json::Value>(&body).is_ok_and(|v| v["step"] == 1200)
    });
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
    let ok = Command::new("kill").args(["-TERM", &server.child.id().to_string()]).status().unwrap().success();
    assert!(ok);
    let code = server.wait_exit("the server after SIGTERM", Duration::from_secs(10));
    assert!(code.success(), "exit status {code}");
    // The log reader thread sees the last lines once the pipe closes.
    wait_until("the shutdown line in the log", Duration::from_secs(10), || {
        server.log().contains("shutting down")
    });
}
