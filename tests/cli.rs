//! End-to-end tests of the `protosac` binary: a tiny training run into a checkpoint, its
//! evaluation, resuming, `rollout`, and the one-line errors of bad input.

use std::path::Path;
use std::process::{Command, Output};

fn protosac(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_protosac")).args(args).output().expect("run protosac")
}

fn ok(args: &[&str]) -> String {
    let out = protosac(args);
    assert!(out.status.success(), "protosac {args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

/// Runs a command that must fail; returns its stderr, which must be one `error:` line.
fn fails(args: &[&str]) -> String {
    let out = protosac(args);
    assert!(!out.status.success(), "protosac {args:?} should fail");
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.starts_with("error"), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "one clear line expected, got: {err}");
    err
}

fn tiny_train(out: &Path, steps: &str, extra: &[&str]) -> String {
    let out = out.to_str().unwrap();
    #[rustfmt::skip]
    let mut args = vec![
        "train", "--env", "Pendulum-v1", "--steps", steps, "--seed", "3", "--out", out,
        "--hp", "learning_starts=100", "--hp", "batch_size=32",
        "--hp", "policy_kwargs=dict(net_arch=[32, 32])", "--checkpoint-every", "150",
    ];
    args.extend_from_slice(extra);
    ok(&args)
}

#[test]
fn train_checkpoint_eval_resume() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let stdout = tiny_train(&run, "300", &["--eval-episodes", "2"]);
    assert!(stdout.contains("trained 300 steps"), "{stdout}");
    assert!(stdout.contains("eval: "), "{stdout}");
    for f in ["agent.safetensors", "checkpoints/step_150.safetensors", "checkpoints/step_300.safetensors"] {
        assert!(run.join(f).is_file(), "missing {f}");
    }
    let model = run.join("agent.safetensors");
    let model = model.to_str().unwrap();
    let json = ok(&["eval", "--model", model, "--episodes", "3", "--seed", "5", "--json"]);
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    let returns: Vec<f64> = v["returns"].as_array().unwrap().iter().map(|r| r.as_f64().unwrap()).collect();
    assert_eq!(returns.len(), 3);
    let mean = returns.iter().sum::<f64>() / 3.0;
    assert!((v["mean"].as_f64().unwrap() - mean).abs() < 1e-9);
    // Pendulum returns per 200-step episode lie in [-16.27·200, 0].
    assert!(returns.iter().all(|r| (-3300.0..=0.0).contains(r)), "{returns:?}");
    assert_eq!(
        json,
        ok(&["eval", "--model", model, "--episodes", "3", "--seed", "5", "--json"]),
        "eval is deterministic"
    );
    let text = ok(&["eval", "--model", model, "--episodes", "2"]);
    assert!(text.contains(" ± ") && text.contains("Pendulum-v1 sac step 300"), "{text}");

    // Resume adds steps to the checkpoint's count.
    let stdout = tiny_train(&run, "100", &["--resume", model, "--eval-episodes", "0"]);
    assert!(stdout.contains("trained 400 steps"), "{stdout}");
    assert!(run.join("checkpoints/step_400.safetensors").is_file());
    let inspect: serde_json::Value = serde_json::from_str(&ok(&["inspect", "--model", model])).unwrap();
    assert_eq!(inspect["config"]["step"], 400);
    assert_eq!(inspect["tensors"]["actor.mu.weight"], serde_json::json!([1, 32]));
}

#[test]
fn rollout_prints_one_json_line_per_step() {
    let dir = tempfile::tempdir().unwrap();
    let actions = dir.path().join("a.json");
    std::fs::write(&actions, "[[0.0], [0.0], [5.0]]").unwrap();
    let a = actions.to_str().unwrap();
    let out = ok(&["rollout", "--env", "Pendulum-v1", "--state", "0,0", "--actions", a]);
    let lines: Vec<serde_json::Value> = out.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 3);
    // Upright and at rest with no torque: stays there, zero cost.
    assert_eq!(lines[0]["obs"], serde_json::json!([1.0, 0.0, 0.0]));
    assert_eq!(lines[0]["reward"], 0.0);
    assert_eq!(lines[0]["terminated"], false);
    // Torque 5 is clipped to 2: cost 0.001·2² = 0.004.
    assert!((lines[2]["reward"].as_f64().unwrap() + 0.004).abs() < 1e-9, "{}", lines[2]);

    // MountainCar from the goal's edge terminates, and stops the rollout there.
    std::fs::write(&actions, "[[1.0], [1.0], [1.0], [1.0]]").unwrap();
    let out =
        protosac(&["rollout", "--env", "MountainCarContinuous-v0", "--state", "0.449,0.05", "--actions", a]);
    let stdout = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<serde_json::Value> = stdout.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 1);
    assert_eq!(lines[0]["terminated"], true);
    assert!((lines[0]["reward"].as_f64().unwrap() - 99.9).abs() < 1e-6);
}

#[test]
fn bad_input_gives_one_clear_line() {
    let dir = tempfile::tempdir().unwrap();
    let actions = dir.path().join("a.json");
    std::fs::write(&actions, "[[0.5]]").unwrap();
    let a = actions.to_str().unwrap();
    assert!(fails(&["rollout", "--env", "CartPole-v9", "--actions", a])
        .contains("unknown environment id `CartPole-v9`"));
    assert!(fails(&["rollout", "--env", "Pendulum-v1", "--state", "1,nan", "--actions", a])
        .contains("not finite"));
    assert!(fails(&["rollout", "--env", "Pendulum-v1", "--state", "1,2,3", "--actions", a])
        .contains("expected 2"));
    assert!(fails(&["rollout", "--env", "Pendulum-v1", "--state", "1,x", "--actions", a])
        .contains("`x` is not a number"));
    assert!(fails(&["rollout", "--env", "Pendulum-v1", "--actions", "/nonexistent/a.json"])
        .contains("/nonexistent/a.json"));
    std::fs::write(&actions, "{\"not\": \"a list\"}").unwrap();
    assert!(fails(&["rollout", "--env", "Pendulum-v1", "--actions", a]).contains("expected a JSON list"));
    std::fs::write(&actions, "[[0.5, 1.0]]").unwrap();
    assert!(fails(&["rollout", "--env", "Pendulum-v1", "--actions", a]).contains("action 0 has 2 values"));

    let out = dir.path().join("run");
    let o = out.to_str().unwrap();
    assert!(
        fails(&["train", "--env", "Nope-v0", "--steps", "10", "--out", o]).contains("unknown environment id")
    );
    assert!(fails(&["train", "--algo", "ppo", "--steps", "10", "--out", o]).contains("unknown algo `ppo`"));
    assert!(fails(&["train", "--hp", "batch_size=-1", "--steps", "10", "--out", o]).contains("batch_size"));
    assert!(fails(&["train", "--hp", "nonsense", "--steps", "10", "--out", o]).contains("KEY=VALUE"));
    assert!(
        fails(&["train", "--device", "tpu", "--steps", "10", "--out", o]).contains("unknown device `tpu`")
    );
    let yaml = dir.path().join("hp.yml");
    std::fs::write(&yaml, "Pendulum-v1:\n  learning_rat: 0.1\n").unwrap();
    assert!(fails(&["train", "--hyperparams", yaml.to_str().unwrap(), "--steps", "10", "--out", o])
        .contains("unsupported key `learning_rat`"));

    let bad = dir.path().join("bad.safetensors");
    std::fs::write(&bad, b"\x10\x00\x00\x00\x00\x00\x00\x00{broken json!!!}").unwrap();
    let e = fails(&["eval", "--model", bad.to_str().unwrap()]);
    assert!(e.contains("bad.safetensors"), "{e}");
    assert!(fails(&["eval", "--model", "/nonexistent/agent.safetensors"])
        .contains("/nonexistent/agent.safetensors"));
}

#[test]
fn protosac_flags_reach_the_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("proto");
    let stdout = tiny_train(
        &run,
        "250",
        &[
            "--algo",
            "protosac",
            "--prototypes",
            "5",
            "--no-orth-loss",
            "--hp",
            "warmup_updates=20",
            "--eval-episodes",
            "1",
        ],
    );
    assert!(stdout.contains("trained 250 steps") && stdout.contains("eval: "), "{stdout}");
    let model = run.join("agent.safetensors");
    let v: serde_json::Value =
        serde_json::from_str(&ok(&["inspect", "--model", model.to_str().unwrap()])).unwrap();
    assert_eq!(v["config"]["algo"], "protosac");
    assert_eq!(v["config"]["protosac"]["n_prototypes"], 5);
    assert_eq!(v["config"]["protosac"]["orth_loss"], false);
    assert_eq!(v["config"]["protosac"]["ent_loss"], true);
    assert_eq!(v["config"]["sim_eps"], 1e-4);
    assert_eq!(v["tensors"]["actor.prototypes"], serde_json::json!([5, 32]));
    assert_eq!(v["tensors"]["actor.tau"], serde_json::json!([5]));
    // Prototype events and the SB3-style monitor are in the run directory.
    assert!(std::fs::read_to_string(run.join("prototype_events.jsonl"))
        .unwrap()
        .contains("prototypes_initialised"));
    let monitor = std::fs::read_to_string(run.join("monitor.csv")).unwrap();
    assert!(monitor.starts_with("r,l,t\n") && monitor.lines().count() == 2, "{monitor}");
    assert!(fails(&[
        "train",
        "--algo",
        "protosac",
        "--prototypes",
        "1",
        "--steps",
        "10",
        "--out",
        run.to_str().unwrap()
    ])
    .contains("n_prototypes must be at least 2"));
}
