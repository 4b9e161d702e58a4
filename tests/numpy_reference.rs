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
