//! `protosac export --onnx` and `--hub`: onnxruntime (the venv's, scripts/onnx_check.py) runs
//! the exported policy on a few hundred states — real states of deterministic episodes and
//! random ones — and agrees to 1e-5 with the torch-free breakdown that `protosac explain`
//! prints (checked against the binary itself on a few states), for ProtoSAC, Shared-PW-Net,
//! SAC, gSDE ProtoSAC and SAC, and CarRacing-v3's CNN ProtoSAC and SAC;
//! `onnx.checker.check_model` passes; the `--hub` folder's model card has rl-zoo3's metadata
//! with the evaluation of the final model.

use crate::common::{fails, ok, read_json, repo, script, venv_command};
use inspector_core::explain::{evaluate, explain, Explanation, Model};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

/// The agreement the rules ask of a second implementation.
const TOLERANCE: f64 = 1e-5;
/// States from deterministic episodes, then random ones.
const EPISODE_STATES: usize = 250;
const RANDOM_STATES: usize = 50;
/// States whose expected outputs come from the `protosac explain` binary itself.
const CLI_STATES: usize = 3;

fn fixture(dir: &str, file: &str) -> PathBuf {
    repo().join("tests/fixtures").join(dir).join(file)
}

/// Real states (two deterministic episodes from seed 7), then uniform ones in [-2, 2] per
/// dimension from a fixed linear congruential stream (no RNG crate in these tests).
fn states(model: &Model) -> Vec<Vec<f32>> {
    let od = model.obs_dim();
    let (_, flat) = evaluate::evaluate_collect(model, &model.info.env_id, 2, 7).unwrap();
    let mut out: Vec<Vec<f32>> = flat.chunks_exact(od).take(EPISODE_STATES).map(|s| s.to_vec()).collect();
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    for _ in 0..RANDOM_STATES {
        out.push(
            (0..od)
                .map(|_| {
                    x = x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
                    ((x >> 40) as f32 / (1u64 << 24) as f32) * 4.0 - 2.0
                })
                .collect(),
        );
    }
    out
}

/// The explanation's numbers per prototype index (the JSON lists them by weight).
fn by_index(
    e: &Explanation,
    field: impl Fn(&inspector_core::explain::breakdown::PrototypeTerm) -> f32,
) -> Vec<f32> {
    let mut v = vec![f32::NAN; e.n_prototypes];
    for p in &e.prototypes {
        v[p.index] = field(p);
    }
    v
}

/// The expected ONNX outputs of each state, as `protosac explain` gives them.
fn expected(explanations: &[Explanation], prototypes: bool) -> Value {
    let action: Vec<&Vec<f32>> = explanations.iter().map(|e| &e.action).collect();
    if !prototypes {
        return json!({ "action": action });
    }
    let sims: Vec<Vec<f32>> = explanations.iter().map(|e| by_index(e, |p| p.similarity)).collect();
    let weights: Vec<Vec<f32>> = explanations.iter().map(|e| by_index(e, |p| p.weight)).collect();
    let top: Vec<usize> = explanations.iter().map(|e| e.most_active.unwrap()).collect();
    let without: Vec<&Vec<f32>> =
        explanations.iter().map(|e| e.action_without_most_active.as_ref().unwrap()).collect();
    json!({ "action": action, "similarities": sims, "weights": weights, "most_active": top,
            "action_without_most_active": without })
}

/// Exports `checkpoint`, runs it under onnxruntime against the breakdown; returns the report.
fn check(checkpoint: &Path, dir: &Path) -> Value {
    let model = Model::load(checkpoint).unwrap();
    let states = states(&model);
    assert_eq!(states.len(), EPISODE_STATES + RANDOM_STATES);
    check_on(checkpoint, &model, &states, dir)
}

fn check_on(checkpoint: &Path, model: &Model, states: &[Vec<f32>], dir: &Path) -> Value {
    let onnx = dir.join("policy.onnx");
    let printed = ok(&["export", "--model", checkpoint.to_str().unwrap(), "--onnx", onnx.to_str().unwrap()]);
    assert!(printed.contains("policy.onnx"), "{printed}");
    let mut explanations: Vec<Explanation> =
        states.iter().map(|s| explain(model, "m", s, None).unwrap()).collect();
    // The first states' expectations are the binary's own output.
    for (k, e) in explanations.iter_mut().take(CLI_STATES).enumerate() {
        // A file rather than --state: a CarRacing frame is 27648 numbers.
        let state_file = dir.join(format!("state{k}.json"));
        std::fs::write(&state_file, json!(states[k]).to_string()).unwrap();
        let state_file = state_file.to_str().unwrap();
        let cli = ok(&["explain", "--model", checkpoint.to_str().unwrap(), "--state-file", state_file]);
        let cli: Explanation = serde_json::from_str(&cli).unwrap();
        assert_eq!(cli.action, e.action, "protosac explain and the library agree");
        *e = cli;
    }
    let prototypes = model.proto().is_some();
    let cases = dir.join("cases.json");
    std::fs::write(
        &cases,
        json!({ "states": states, "expected": expected(&explanations, prototypes) }).to_string(),
    )
    .unwrap();
    let out = venv_command("python").arg(script("onnx_check.py")).arg(&onnx).arg(&cases).output().unwrap();
    assert!(out.status.success(), "onnx_check.py failed:\n{}", String::from_utf8_lossy(&out.stderr));
    let report: Value = serde_json::from_slice(&out.stdout).unwrap();
    println!("{}: {report}", checkpoint.display());
    assert_eq!(report["checker"], "ok");
    // The batch dimension is dynamic: one state alone gives its row of the big batch.
    assert!(report["batch_one_max_abs_diff"].as_f64().unwrap() <= TOLERANCE, "{report}");
    assert_eq!(report["inputs"]["obs"], json!(["batch", model.obs_dim()]));
    let a = model.act_dim();
    assert_eq!(report["outputs"]["action"], json!(["batch", a]));
    let diffs = report["max_abs_diff"].as_object().unwrap();
    for (name, d) in diffs {
        assert!(d.as_f64().unwrap() <= TOLERANCE, "{name} differs by {d}: {report}");
    }
    if prototypes {
        let n = model.n_prototypes();
        assert_eq!(diffs.len(), 5, "{report}");
        assert_eq!(report["outputs"]["weights"], json!(["batch", n]));
        assert_eq!(report["outputs"]["most_active"], json!(["batch"]));
        assert_eq!(report["dtypes"]["most_active"], "int64");
        assert_eq!(report["most_active_mismatch"], 0);
    } else {
        assert_eq!(report["outputs"].as_object().unwrap().len(), 1, "{report}");
    }
    report
}

#[test]
fn onnx_export_agrees_with_explain_for_protosac_shared_pw_net_and_sac() {
    let dir = tempfile::tempdir().unwrap();
    for (sub, file) in [
        ("models", "pendulum-protosac-seed0.safetensors"),
        ("heads", "pendulum-shared_pw_net.safetensors"),
        ("models", "pendulum-sac-seed0.safetensors"),
        ("heads", "mountaincar-protosac-gsde.safetensors"),
    ] {
        let d = dir.path().join(file);
        std::fs::create_dir_all(&d).unwrap();
        check(&fixture(sub, file), &d);
    }
}

#[test]
fn onnx_export_of_gsde_sac_clips_the_mean() {
    // A tiny gSDE SAC on MountainCar (gSDE is its default), as the gSDE tests train one.
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    #[rustfmt::skip]
    ok(&["train", "--env", "MountainCarContinuous-v0", "--algo", "sac", "--steps", "256", "--seed", "2",
         "--out", run.to_str().unwrap(), "--eval-episodes", "0", "--record", "none", "--threads", "1",
         "--hp", "batch_size=32", "--hp", "gradient_steps=4", "--hp", "policy_kwargs=dict(net_arch=[32, 32])"]);
    let checkpoint = run.join("agent.safetensors");
    assert!(Model::load(&checkpoint).unwrap().config["hyperparams"]["use_sde"] == json!(true));
    check(&checkpoint, dir.path());
}

#[test]
fn onnx_export_of_image_observation_models_agrees_with_explain() {
    // Tiny CarRacing-v3 runs with NatureCNN encoders, as the image-observation tests train them.
    let dir = tempfile::tempdir().unwrap();
    let env = "CarRacing-v3";
    // Real frames (a few steps of one track with some gas and steering), and noise frames.
    let mut e = inspector_core::envs::make_env(env).unwrap();
    e.reset(Some(5)).unwrap();
    let mut frames: Vec<Vec<f32>> =
        (0..40).map(|k| e.step(&[((k as f32) * 0.3).sin(), 0.6, 0.0]).unwrap().obs).skip(28).collect();
    let od = frames[0].len();
    let mut x: u64 = 7;
    for _ in 0..4 {
        frames.push(
            (0..od)
                .map(|_| {
                    x = x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
                    ((x >> 56) as f32).floor()
                })
                .collect(),
        );
    }
    for algo in ["protosac", "sac"] {
        let run = dir.path().join(algo);
        #[rustfmt::skip]
        ok(&["train", "--env", env, "--algo", algo, "--steps", "140", "--seed", "3", "--threads", "1",
             "--out", run.to_str().unwrap(), "--eval-episodes", "0", "--record", "none",
             "--prototypes", "4", "--hp", "learning_starts=100", "--hp", "batch_size=8",
             "--hp", "buffer_size=500", "--hp", "policy_kwargs=dict(net_arch=[32, 32])"]);
        let checkpoint = run.join("agent.safetensors");
        let model = Model::load(&checkpoint).unwrap();
        assert!(model.image_encoder().is_some());
        check_on(&checkpoint, &model, &frames, &run);
    }
}

#[test]
fn export_hub_lays_out_a_model_repository_with_rl_zoo3_metadata() {
    let dir = tempfile::tempdir().unwrap();
    let hub = dir.path().join("hub");
    let checkpoint = fixture("models", "pendulum-protosac-seed0.safetensors");
    let printed = ok(&[
        "export",
        "--model",
        checkpoint.to_str().unwrap(),
        "--hub",
        hub.to_str().unwrap(),
        "--hub-eval-episodes",
        "3",
        "--hub-eval-seed",
        "5",
    ]);
    assert!(printed.contains("mean_reward"), "{printed}");
    for f in ["README.md", "policy.onnx", "results.json", "replay.gif", "pendulum-protosac-seed0.safetensors"]
    {
        assert!(hub.join(f).is_file(), "{f} missing in {}", hub.display());
    }
    assert_eq!(
        std::fs::read(hub.join("pendulum-protosac-seed0.safetensors")).unwrap(),
        std::fs::read(&checkpoint).unwrap()
    );
    // The evaluation is the torch-free one of the final model, episode k seeded 5 + k.
    let model = Model::load(&checkpoint).unwrap();
    let r = evaluate::evaluate(&model, "Pendulum-v1", 3, 5).unwrap();
    let value = format!("{:.2} +/- {:.2}", r.mean, r.std);
    let results = read_json(&hub.join("results.json"));
    assert_eq!(results["mean_reward"].as_f64().unwrap(), r.mean);
    assert_eq!(results["std_reward"].as_f64().unwrap(), r.std);
    assert_eq!(results["n_eval_episodes"], 3);
    assert_eq!(results["is_deterministic"], true);
    // The card's YAML front matter, parsed by PyYAML as the Hub does (huggingface_hub's
    // metadata_load), and the datetime by Python's ISO parser.
    let parse = r#"
import datetime, json, re, sys, yaml
text = open(sys.argv[1], encoding="utf8").read()
m = re.match(r"^---\n(.*?)\n---\n", text, re.S)
meta = yaml.safe_load(m.group(1))
datetime.datetime.fromisoformat(json.load(open(sys.argv[2]))["eval_datetime"])
print(json.dumps({"meta": meta, "body": text[m.end():]}))
"#;
    let out = venv_command("python")
        .args(["-c", parse])
        .arg(hub.join("README.md"))
        .arg(hub.join("results.json"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let card: Value = serde_json::from_slice(&out.stdout).unwrap();
    let meta = &card["meta"];
    assert_eq!(meta["library_name"], "protosac-inspector");
    let tags: Vec<&str> = meta["tags"].as_array().unwrap().iter().map(|t| t.as_str().unwrap()).collect();
    for t in ["Pendulum-v1", "deep-reinforcement-learning", "reinforcement-learning"] {
        assert!(tags.contains(&t), "{tags:?}");
    }
    // huggingface_hub's metadata_eval_result layout, as rl-zoo3's cards have it.
    let index = &meta["model-index"][0];
    assert_eq!(index["name"], "ProtoSAC");
    let result = &index["results"][0];
    assert_eq!(result["task"], json!({"type": "reinforcement-learning", "name": "reinforcement-learning"}));
    assert_eq!(result["dataset"], json!({"name": "Pendulum-v1", "type": "Pendulum-v1"}));
    assert_eq!(
        result["metrics"][0],
        json!({"type": "mean_reward", "value": value, "name": "mean_reward", "verified": false})
    );
    let body = card["body"].as_str().unwrap();
    assert!(body.contains("# **ProtoSAC** agent playing **Pendulum-v1**"), "{body}");
    assert!(body.contains("action_without_most_active"), "{body}");
    // The replay: the evaluation's first episode (seed 5), every step a frame (Pendulum-v1's
    // time limit is 200), shown on the card.
    let replay = inspector_core::explain::video::read_gif(&hub.join("replay.gif")).unwrap();
    assert_eq!(replay.len(), r.lengths[0], "one frame per step");
    assert!(body.contains("](replay.gif)"), "{body}");
    // The hub's ONNX file is the one `--onnx` writes.
    let alone = dir.path().join("alone.onnx");
    ok(&["export", "--model", checkpoint.to_str().unwrap(), "--onnx", alone.to_str().unwrap()]);
    assert_eq!(std::fs::read(&alone).unwrap(), std::fs::read(hub.join("policy.onnx")).unwrap());
}

#[test]
fn export_refuses_what_it_cannot_write() {
    let dir = tempfile::tempdir().unwrap();
    let checkpoint = fixture("models", "pendulum-sac-seed0.safetensors");
    let hub = dir.path().join("hub");
    let err = fails(&[
        "export",
        "--model",
        checkpoint.to_str().unwrap(),
        "--hub",
        hub.to_str().unwrap(),
        "--hub-eval-episodes",
        "0",
    ]);
    assert!(err.contains("--hub-eval-episodes") && err.contains("between 1 and"), "{err}");
    assert!(!hub.exists(), "nothing written on a refused command");
    let missing = dir.path().join("missing.safetensors");
    let err = fails(&["export", "--model", missing.to_str().unwrap(), "--onnx", "x.onnx"]);
    assert!(err.contains("missing.safetensors"), "{err}");
    // Neither --onnx nor --hub: clap names what is missing.
    let out = crate::common::protosac(&["export", "--model", checkpoint.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--onnx"));
}
