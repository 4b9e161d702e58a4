//! docs/checkpoint-format.md is normative: a NumPy-only reader (scripts/numpy_policy.py, run
//! with the managed venv's Python) must recompute the deterministic actions of a checkpoint
//! that the Rust trainer wrote.

use crate::common::{fixture_model, get_json, protosac_command, script, start_server, venv_command};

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
    let st = protosac_command()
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
    let out = venv_command("python")
        .arg(script("numpy_policy.py"))
        .args([model.to_str().unwrap(), obs_file.to_str().unwrap()])
        .output()
        .expect("run the venv's python");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let numpy: Vec<Vec<f64>> = serde_json::from_slice(&out.stdout).unwrap();

    let policy = inspector_core::eval::load_policy(&model, tch::Device::Cpu).unwrap();
    let flat: Vec<f32> = observations.concat();
    let ours = policy.deterministic_actions(&flat, observations.len());
    let space = inspector_core::checkpoint::read_config(&model).unwrap().action_space;
    assert_eq!(numpy.len(), observations.len(), "one NumPy action per observation");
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
    let teacher = fixture_model("pendulum-sac-seed0.safetensors");
    #[rustfmt::skip]
    let st = protosac_command()
        .args(["distill", "--teacher", teacher.to_str().unwrap(), "--out", out.to_str().unwrap(), "--states", "400",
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
    let numpy_run = |extra: &[&str]| -> Vec<serde_json::Value> {
        let np = venv_command("python")
            .arg(script("numpy_policy.py"))
            .args([model.to_str().unwrap(), obs_file.to_str().unwrap()])
            .args(extra)
            .output()
            .expect("run the venv's python");
        assert!(np.status.success(), "{}", String::from_utf8_lossy(&np.stderr));
        let out: Vec<serde_json::Value> = serde_json::from_slice(&np.stdout).unwrap();
        assert_eq!(out.len(), observations.len(), "one NumPy answer per observation");
        out
    };
    let numpy = numpy_run(&["--explain"]);
    // The plain action recipe reads a Shared-PW-Net too (it is not sent to the SAC branch).
    let actions = numpy_run(&[]);

    let server = start_server(&models, &[]);
    let close = |a: &serde_json::Value, b: &serde_json::Value, what: &str| {
        let (a, b) = (a.as_f64().unwrap(), b.as_f64().unwrap());
        assert!((a - b).abs() < 1e-5, "{what}: {a} vs numpy {b}");
    };
    for ((o, n), a) in observations.iter().zip(&numpy).zip(&actions) {
        close(&a[0], &n["action"][0], "plain recipe vs --explain action");
        let state: Vec<String> = o.iter().map(|v| v.to_string()).collect();
        let cli = protosac_command()
            .args(["explain", "--model", model.to_str().unwrap(), "--state", &state.join(",")])
            .output()
            .unwrap();
        assert!(cli.status.success(), "{}", String::from_utf8_lossy(&cli.stderr));
        let from_cli: serde_json::Value = serde_json::from_slice(&cli.stdout).unwrap();
        let from_server =
            get_json(&server.at(&format!("/explain?model=spw:agent&state={}", state.join(","))));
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
            assert_eq!(e["prototypes"].as_array().unwrap().len(), 5);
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
