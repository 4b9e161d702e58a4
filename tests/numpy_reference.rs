//! docs/checkpoint-format.md is normative: a NumPy-only reader (scripts/numpy_policy.py, run
//! with the managed venv's Python) must recompute the deterministic actions of a checkpoint
//! that the Rust trainer wrote.

use std::process::Command;

fn venv_python() -> std::path::PathBuf {
    let venv = std::env::var_os("PROTOSAC_VENV").map(std::path::PathBuf::from).unwrap_or_else(|| {
        std::path::PathBuf::from(std::env::var("HOME").unwrap()).join(".cache/protosac/torch-2.13.0")
    });
    venv.join("bin/python")
}

#[test]
fn numpy_recomputes_the_sac_action() {
    check_numpy("sac", &[]);
}

#[test]
fn numpy_recomputes_the_protosac_action_from_interpretable_tensors() {
    check_numpy(
        "protosac",
        &["--prototypes", "8", "--hp", "warmup_updates=30", "--hp", "encoder_arch=[32, 16]"],
    );
}

fn check_numpy(algo: &str, extra: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let bin = env!("CARGO_BIN_EXE_protosac");
    let st = Command::new(bin)
        .args([
            "train",
            "--env",
            "Pendulum-v1",
            "--algo",
            algo,
            "--steps",
            "200",
            "--seed",
            "1",
            "--eval-episodes",
            "0",
        ])
        .args(["--hp", "learning_starts=50", "--hp", "batch_size=16", "--out", run.to_str().unwrap()])
        .args(extra)
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let model = run.join("agent.safetensors");

    let observations: Vec<Vec<f32>> = (0..16)
        .map(|i| vec![((i as f32) * 0.4).cos(), ((i as f32) * 0.4).sin(), (i as f32 - 8.0) * 0.9])
        .collect();
    let obs_file = dir.path().join("obs.json");
    std::fs::write(&obs_file, serde_json::to_string(&observations).unwrap()).unwrap();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../scripts/numpy_policy.py");
    let out = Command::new(venv_python())
        .args([script, model.to_str().unwrap(), obs_file.to_str().unwrap()])
        .output();
    let out = out.expect("run the venv's python (make setup creates it)");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let numpy: Vec<Vec<f64>> = serde_json::from_slice(&out.stdout).unwrap();

    let policy = inspector_core::eval::load_policy(&model, tch::Device::Cpu).unwrap();
    let flat: Vec<f32> = observations.concat();
    let ours = policy.deterministic_actions(&flat, observations.len());
    let space = inspector_core::checkpoint::read_config(&model).unwrap().action_space;
    for (i, n) in numpy.iter().enumerate() {
        let env_action = space.unscale(&ours[i..i + 1]);
        assert!((env_action[0] as f64 - n[0]).abs() < 1e-5, "obs {i}: rust {env_action:?} numpy {n:?}");
    }
}

/// `protosac explain` and the server's `GET /explain` of a Shared-PW-Net (eq. 9) against the
/// NumPy recomputation of docs/checkpoint-format.md, to 1e-5: similarities, contributions
/// W_{·i}·sim_i, the prediction, the action, the most active (most similar) prototype and the
/// action without it.
#[test]
fn numpy_recomputes_the_shared_pw_net_explanation() {
    let dir = tempfile::tempdir().unwrap();
    let models = dir.path().join("models");
    let out = models.join("spw");
    let bin = env!("CARGO_BIN_EXE_protosac");
    let teacher =
        concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/fixtures/models/pendulum-sac-seed0.safetensors");
    #[rustfmt::skip]
    let st = Command::new(bin)
        .args(["distill", "--teacher", teacher, "--out", out.to_str().unwrap(), "--states", "400",
               "--epochs", "3", "--prototypes", "5", "--hp", "head_epochs=2", "--hp", "latent_dim=6",
               "--eval-episodes", "0"])
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let model = out.join("agent.safetensors");
    let observations: Vec<Vec<f32>> = (0..12)
        .map(|i| vec![((i as f32) * 0.5).cos(), ((i as f32) * 0.5).sin(), (i as f32 - 6.0) * 1.1])
        .collect();
    let obs_file = dir.path().join("obs.json");
    std::fs::write(&obs_file, serde_json::to_string(&observations).unwrap()).unwrap();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../scripts/numpy_policy.py");
    let np = Command::new(venv_python())
        .args([script, model.to_str().unwrap(), obs_file.to_str().unwrap(), "--explain"])
        .output()
        .expect("run the venv's python (make setup creates it)");
    assert!(np.status.success(), "{}", String::from_utf8_lossy(&np.stderr));
    let numpy: Vec<serde_json::Value> = serde_json::from_slice(&np.stdout).unwrap();

    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let server_bin = std::path::Path::new(bin).with_file_name("protosac-serve");
    let server = Command::new(server_bin)
        .args(["--models", models.to_str().unwrap(), "--addr", &format!("127.0.0.1:{port}")])
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    struct Kill(std::process::Child);
    impl Drop for Kill {
        fn drop(&mut self) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
    let _server = Kill(server);
    let base = format!("http://127.0.0.1:{port}");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    while ureq::get(&format!("{base}/readyz")).call().is_err() {
        assert!(std::time::Instant::now() < deadline, "server not ready");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }

    let close = |a: &serde_json::Value, b: &serde_json::Value, what: &str| {
        let (a, b) = (a.as_f64().unwrap(), b.as_f64().unwrap());
        assert!((a - b).abs() < 1e-5, "{what}: {a} vs numpy {b}");
    };
    for (o, n) in observations.iter().zip(&numpy) {
        let state: Vec<String> = o.iter().map(|v| v.to_string()).collect();
        let cli = Command::new(bin)
            .args(["explain", "--model", model.to_str().unwrap(), "--state", &state.join(",")])
            .output()
            .unwrap();
        assert!(cli.status.success(), "{}", String::from_utf8_lossy(&cli.stderr));
        let from_cli: serde_json::Value = serde_json::from_slice(&cli.stdout).unwrap();
        let url = format!("{base}/explain?model=spw:agent&state={}", state.join(","));
        let from_server: serde_json::Value =
            serde_json::from_str(&ureq::get(&url).call().unwrap().body_mut().read_to_string().unwrap())
                .unwrap();
        for e in [&from_cli, &from_server] {
            assert_eq!(e["head"], "linear");
            assert_eq!(e["most_active"], n["most_active"]);
            close(&e["action"][0], &n["action"][0], "action");
            close(&e["mean"][0], &n["mean"][0], "W·sim");
            close(
                &e["action_without_most_active"][0],
                &n["action_without_most_active"][0],
                "without most active",
            );
            for p in e["prototypes"].as_array().unwrap() {
                let i = p["index"].as_u64().unwrap() as usize;
                close(&p["similarity"], &n["similarity"][i], "similarity");
                close(&p["weight"], &n["weights"][i], "weight");
                close(&p["contribution"][0], &n["contribution"][i][0], "contribution");
                assert!(p["tau"].is_null() && p["sigma"].is_null());
            }
        }
    }
}
