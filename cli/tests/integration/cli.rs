//! End-to-end tests of the `protosac` binary: a tiny training run into a checkpoint, its
//! evaluation, resuming, `rollout`, and the one-line errors of bad input.

use crate::common::{fails, ok, protosac, protosac_command};
use std::path::Path;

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

/// A checkpoint file as a reader sees it: complete (safetensors header and every tensor's
/// bytes present) or not. Used while a run writes, to catch a torn write.
fn complete_safetensors(bytes: &[u8]) -> bool {
    if bytes.len() < 8 {
        return false;
    }
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let Some(header) = bytes.get(8..8 + n) else { return false };
    let Ok(v) = serde_json::from_slice::<serde_json::Value>(header) else { return false };
    let end = v
        .as_object()
        .unwrap()
        .iter()
        .filter(|(k, _)| *k != "__metadata__")
        .map(|(_, t)| t["data_offsets"][1].as_u64().unwrap() as usize)
        .max()
        .unwrap_or(0);
    bytes.len() == 8 + n + end
}

#[test]
fn evaluations_during_training_and_the_best_model() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let o = run.to_str().unwrap().to_string();
    #[rustfmt::skip]
    let args = ["train", "--env", "Pendulum-v1", "--steps", "450", "--seed", "3", "--out", &o,
        "--hp", "learning_starts=100", "--hp", "batch_size=32", "--hp", "policy_kwargs=dict(net_arch=[32, 32])",
        "--eval-freq", "100", "--eval-episodes", "3", "--record", "none"];
    // Read best.safetensors as often as possible while the run writes it: every read must be
    // a whole file (atomic rename), never a torn one.
    let mut child = protosac_command()
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let best = run.join("best.safetensors");
    let mut reads = 0;
    while child.try_wait().unwrap().is_none() {
        if let Ok(bytes) = std::fs::read(&best) {
            assert!(complete_safetensors(&bytes), "a torn best.safetensors ({} bytes)", bytes.len());
            reads += 1;
        }
    }
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(reads > 0, "best.safetensors never seen while training");
    assert!(stdout.contains("5 evaluations took"), "{stdout}");

    // evaluations.csv: one row per 100 steps and the final one at 450, each with every
    // episode's return and length.
    let csv = std::fs::read_to_string(run.join("evaluations.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some("step,mean,std,episodes,time,eval_seconds,returns,lengths"));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    let steps: Vec<&str> = rows.iter().map(|r| r[0]).collect();
    assert_eq!(steps, ["100", "200", "300", "400", "450"]);
    let mut max: Option<(f64, &str)> = None;
    for r in &rows {
        assert_eq!(r.len(), 8, "{r:?}");
        let returns: Vec<f64> = r[6].split(' ').map(|v| v.parse().unwrap()).collect();
        let lengths: Vec<usize> = r[7].split(' ').map(|v| v.parse().unwrap()).collect();
        assert_eq!((returns.len(), lengths.len(), r[3]), (3, 3, "3"), "{r:?}");
        assert_eq!(lengths, [200, 200, 200]);
        let mean: f64 = r[1].parse().unwrap();
        assert!((mean - returns.iter().sum::<f64>() / 3.0).abs() < 1e-9, "{r:?}");
        // First of equal means wins, as SB3's EvalCallback.
        if max.is_none_or(|(m, _)| mean > m) {
            max = Some((mean, r[0]));
        }
    }
    let (max_mean, max_step) = max.unwrap();

    // best.safetensors holds the best row's evaluation; evaluated again with the same seeds
    // (seed 3 + 1_000_000 on) it gives the same returns.
    let b = best.to_str().unwrap();
    let inspect: serde_json::Value = serde_json::from_str(&ok(&["inspect", "--model", b])).unwrap();
    let e = &inspect["config"]["evaluation"];
    assert_eq!(e["mean"].as_f64().unwrap(), max_mean, "{e}");
    assert_eq!(e["step"].to_string(), max_step);
    assert_eq!(inspect["config"]["step"].to_string(), max_step);
    let again: serde_json::Value =
        serde_json::from_str(&ok(&["eval", "--model", b, "--episodes", "3", "--seed", "1000003", "--json"]))
            .unwrap();
    assert_eq!(again["returns"], e["returns"]);
    // The final model stays agent.safetensors, at the last step.
    let a = run.join("agent.safetensors");
    let final_cfg: serde_json::Value =
        serde_json::from_str(&ok(&["inspect", "--model", a.to_str().unwrap()])).unwrap();
    assert_eq!(final_cfg["config"]["step"], 450);
    assert!(final_cfg["config"].get("evaluation").is_none());
    // No temp file of an atomic write is left behind.
    let leftovers: Vec<String> = std::fs::read_dir(&run)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");

    // A resumed run appends its rows and keeps the best unless it beats it.
    let before = std::fs::read(&best).unwrap();
    let mut resume = args.to_vec();
    resume[4] = "100";
    resume.extend(["--resume", a.to_str().unwrap()]);
    ok(&resume);
    let csv = std::fs::read_to_string(run.join("evaluations.csv")).unwrap();
    let steps: Vec<&str> = csv.lines().skip(1).map(|l| l.split(',').next().unwrap()).collect();
    assert_eq!(steps, ["100", "200", "300", "400", "450", "500", "550"]);
    let last: Vec<f64> = csv.lines().skip(6).map(|l| l.split(',').nth(1).unwrap().parse().unwrap()).collect();
    if last.iter().all(|m| *m <= max_mean) {
        assert_eq!(std::fs::read(&best).unwrap(), before, "best.safetensors replaced by a worse model");
    }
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
fn negative_values_in_the_plain_form() {
    let dir = tempfile::tempdir().unwrap();
    let actions = dir.path().join("a.json");
    std::fs::write(&actions, "[[0.0]]").unwrap();
    let a = actions.to_str().unwrap();
    // θ = −0.5, θ̇ = 1 with no torque: θ̇' = 1 + 15·sin(−0.5)·0.05, θ' = −0.5 + θ̇'·0.05.
    let out = ok(&["rollout", "--env", "Pendulum-v1", "--state", "-0.5,1.0", "--actions", a]);
    let line: serde_json::Value = serde_json::from_str(out.lines().next().unwrap()).unwrap();
    let thdot = 1.0 + 15.0 * (-0.5f64).sin() * 0.05;
    let th = -0.5 + thdot * 0.05;
    let obs: Vec<f64> = line["obs"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    for (got, want) in obs.iter().zip([th.cos(), th.sin(), thdot]) {
        assert!((got - want).abs() < 1e-5, "{obs:?}");
    }
    // A bad element of a negative vector is one clear line naming the option.
    let err = fails(&["rollout", "--env", "Pendulum-v1", "--state", "-0.5,x", "--actions", a]);
    assert!(err.contains("--state") && err.contains("`x` is not a number"), "{err}");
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
