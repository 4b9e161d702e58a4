//! `protosac distill`: a tiny distillation of the fixture SAC teacher, then `eval` and
//! `inspect` on what it wrote, and the one-line errors of bad settings and a wrong teacher.

use crate::common::{fixture_model, protosac_command};

#[test]
fn cli_distill_then_eval_and_inspect() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("spw");
    let teacher = fixture_model("pendulum-sac-seed0.safetensors");
    #[rustfmt::skip]
    let run = protosac_command()
        .args(["distill", "--teacher", teacher.to_str().unwrap(), "--out", out.to_str().unwrap(),
               "--states", "300", "--epochs", "2", "--prototypes", "3", "--seed", "1",
               "--hp", "head_epochs=1", "--hp", "latent_dim=4", "--eval-episodes", "1"])
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(stdout.contains("imitation MSE") && stdout.contains("fidelity"), "{stdout}");
    let model = out.join("agent.safetensors");
    let eval = protosac_command()
        .args(["eval", "--model", model.to_str().unwrap(), "--episodes", "1"])
        .output()
        .unwrap();
    assert!(eval.status.success(), "{}", String::from_utf8_lossy(&eval.stderr));
    assert!(String::from_utf8_lossy(&eval.stdout).contains("shared_pw_net"));
    let inspect = protosac_command().args(["inspect", "--model", model.to_str().unwrap()]).output().unwrap();
    let json: serde_json::Value = serde_json::from_slice(&inspect.stdout).unwrap();
    assert_eq!(json["config"]["distill"]["hyperparams"]["pool_size"], 6);
    assert_eq!(json["tensors"]["actor.prototypes"], serde_json::json!([3, 4]));

    // Bad settings: one clear line.
    let bad = protosac_command()
        .args([
            "distill",
            "--teacher",
            teacher.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--hp",
            "nope=1",
        ])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("unknown distillation key `nope`"));
    // A ProtoSAC checkpoint is no teacher.
    let proto = fixture_model("pendulum-protosac-seed0.safetensors");
    let bad = protosac_command()
        .args([
            "distill",
            "--teacher",
            proto.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--states",
            "300",
        ])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(
        String::from_utf8_lossy(&bad.stderr).contains("expected sac"),
        "{}",
        String::from_utf8_lossy(&bad.stderr)
    );
}
