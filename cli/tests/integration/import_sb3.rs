//! `protosac import --sb3` on real Stable-Baselines3 2.9 zips trained here
//! (scripts/sb3_import_fixture.py, in the managed venv): SAC with [64, 64], and SAC with gSDE,
//! `use_expln`, separate actor / critic sizes and a fixed α. Our deterministic actions (the
//! torch-free model eval, serve and report run) must equal `model.predict(obs,
//! deterministic=True)` to 1e-5 on 300 states, gSDE's std SB3's distribution's; then eval,
//! explain, the server, distill --teacher and report take the imported files, and what the
//! import must refuse is refused in one line.

use crate::common::*;
use inspector_core::explain::evaluate::Policy;
use inspector_core::explain::model::{Model, Net};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// SB3 training steps per zip (the "a few thousand"), the first 1000 random
/// (scripts/sb3_import_fixture.py's LEARNING_STARTS).
const FIXTURE_STEPS: &str = "2000";
/// Agreement asked for between our actions (and gSDE stds) and SB3's.
const TOL: f32 = 1e-5;

/// Runs scripts/sb3_import_fixture.py into a new temporary directory.
fn make_fixture(only: &str) -> tempfile::TempDir {
    let dir = tempfile::Builder::new().prefix("sb3-import-").tempdir().unwrap();
    let out = venv_command("python")
        .arg(script("sb3_import_fixture.py"))
        .args(["--out", dir.path().to_str().unwrap(), "--steps", FIXTURE_STEPS, "--only", only])
        .output()
        .expect("run the SB3 fixture");
    assert!(
        out.status.success(),
        "sb3_import_fixture.py failed (stable-baselines3 missing? `scripts/setup-venv.sh --test`):\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    eprintln!("sb3 fixture ({only}): {}", String::from_utf8_lossy(&out.stdout).trim());
    dir
}

/// The trained zips and their predictions, made once per test process (kept: a static is
/// never dropped; a few hundred KB).
fn fixture() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| make_fixture("trained").keep())
}

fn import(zip: &Path, env: &str, out: &Path) -> String {
    ok(&["import", "--sb3", zip.to_str().unwrap(), "--env", env, "--out", out.to_str().unwrap()])
}

fn floats(v: &serde_json::Value) -> Vec<f32> {
    v.as_array()
        .unwrap()
        .iter()
        .flat_map(|r| r.as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32))
        .collect()
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// Imports `name`.zip and checks our actions (and gSDE stds) against SB3's on its states.
fn agrees_with_sb3(name: &str, out: &Path) -> Model {
    let printed = import(&fixture().join(format!("{name}.zip")), "Pendulum-v1", out);
    assert!(printed.contains("imported SB3 SAC"), "{printed}");
    let model = Model::load(&out.join("agent.safetensors")).unwrap();
    let expected = read_json(&fixture().join(format!("{name}.json")));
    let states = floats(&expected["states"]);
    let n = states.len() / 3;
    assert_eq!(n, 300);
    let ours: Vec<f32> = model
        .deterministic_actions(&states, n)
        .chunks(1)
        .flat_map(|a| model.info.action_space.unscale(a))
        .collect();
    let theirs = floats(&expected["actions"]);
    close(&ours, &theirs, TOL, &format!("{name}: action vs SB3 predict"));
    eprintln!("{name}: max |ours − SB3 predict| over {n} states: {:e}", max_diff(&ours, &theirs));
    if let Some(k) = expected["std_states"].as_u64() {
        let Net::Sac(net) = &model.net else { panic!("a SAC model") };
        let stds: Vec<f32> = states.chunks(3).take(k as usize).flat_map(|s| net.forward(s).std).collect();
        let theirs = floats(&expected["std"]);
        close(&stds, &theirs, TOL, &format!("{name}: gSDE std vs SB3's"));
        eprintln!("{name}: max |std − SB3's| over {k} states: {:e}", max_diff(&stds, &theirs));
    }
    model
}

#[test]
fn imported_sac_acts_as_sb3_predict_with_and_without_gsde() {
    let tmp = tempfile::tempdir().unwrap();
    let plain = agrees_with_sb3("sac", &tmp.path().join("sac"));
    let cfg = &plain.config;
    assert_eq!(cfg["architecture"]["actor_net_arch"], serde_json::json!([64, 64]));
    assert_eq!(cfg["hyperparams"]["use_sde"], false);
    assert_eq!(cfg["hyperparams"]["learning_rate"], 1e-3);
    assert_eq!(cfg["step"], 2000);

    let sde = agrees_with_sb3("sac_sde", &tmp.path().join("sac_sde"));
    let cfg = &sde.config;
    assert_eq!(cfg["architecture"]["actor_net_arch"], serde_json::json!([64, 32]));
    assert_eq!(cfg["architecture"]["critic_net_arch"], serde_json::json!([32, 32]));
    assert_eq!(cfg["hyperparams"]["use_sde"], true);
    assert_eq!(cfg["hyperparams"]["ent_coef"], serde_json::json!({"mode": "fixed", "value": 0.05}));
    assert!((cfg["ent_coef"].as_f64().unwrap() - 0.05).abs() < 1e-7, "{}", cfg["ent_coef"]);
    let record = read_json(&tmp.path().join("sac_sde/import.json"));
    assert!(record["notes"].to_string().contains("use_expln"), "{record}");

    // The other tools take it: eval, explain (the same action), the server, distill, report.
    let model = tmp.path().join("sac/agent.safetensors");
    let model = model.to_str().unwrap();
    let eval: serde_json::Value =
        serde_json::from_str(&ok(&["eval", "--model", model, "--episodes", "2", "--json"])).unwrap();
    assert!(eval["mean"].as_f64().unwrap().is_finite(), "{eval}");
    let expected = read_json(&fixture().join("sac.json"));
    let state: Vec<String> = floats(&expected["states"])[..3].iter().map(|v| v.to_string()).collect();
    let explained: serde_json::Value =
        serde_json::from_str(&ok(&["explain", "--model", model, "--state", &state.join(",")])).unwrap();
    close(
        &floats(&serde_json::json!([explained["action"]])),
        &floats(&expected["actions"])[..1],
        TOL,
        "explain",
    );
    let server = start_server(tmp.path(), &[]);
    let served = get_json(&server.at(&format!("/explain?model=sac:agent&state={}", state.join(","))));
    assert_eq!(served["action"], explained["action"]);
    drop(server);
    let spw = tmp.path().join("spw");
    ok(&[
        "distill",
        "--teacher",
        model,
        "--out",
        spw.to_str().unwrap(),
        "--states",
        "1000",
        "--epochs",
        "2",
        "--eval-episodes",
        "1",
    ]);
    let report = tmp.path().join("report");
    ok(&[
        "report",
        "--model",
        model,
        "--model",
        spw.join("agent.safetensors").to_str().unwrap(),
        "--episodes",
        "2",
        "--out",
        report.to_str().unwrap(),
    ]);
    assert!(report.join("report.json").is_file());
}

#[test]
fn what_the_import_cannot_hold_is_refused_in_one_line() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let refused = |zip: &Path, env: &str| {
        let e =
            fails(&["import", "--sb3", zip.to_str().unwrap(), "--env", env, "--out", out.to_str().unwrap()]);
        assert!(!out.join("agent.safetensors").exists(), "{e}");
        e
    };
    // Untrained zips: this test need not wait for the other's training.
    let untrained = make_fixture("untrained");
    let fx = untrained.path();
    for (zip, env, says) in [
        ("ppo.zip", "Pendulum-v1", "a PPO model"),
        ("td3.zip", "Pendulum-v1", "a TD3 model"),
        ("sac_cnn.zip", "CarRacing-v3", "CnnPolicy"),
        ("sac_tanh.zip", "Pendulum-v1", "activation_fn <class 'torch.nn.modules.activation.Tanh'>"),
        ("sac_sde_noclip.zip", "Pendulum-v1", "gSDE with clip_mean 0"),
        (
            "sac_untrained.zip",
            "MountainCarContinuous-v0",
            "the env has 2 observation and 1 action values, the SB3 model 3 and 1",
        ),
    ] {
        let e = refused(&fx.join(zip), env);
        assert!(e.contains(says), "{zip} on {env}: {e}");
    }
    // Not a zip, and a zip cut short.
    let junk = tmp.path().join("junk.zip");
    std::fs::write(&junk, b"not a zip").unwrap();
    assert!(refused(&junk, "Pendulum-v1").contains("not a readable zip file"));
    let cut = tmp.path().join("cut.zip");
    let bytes = std::fs::read(fx.join("sac_untrained.zip")).unwrap();
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    assert!(refused(&cut, "Pendulum-v1").contains("cut.zip"));
    // rl-zoo3's layout with VecNormalize statistics: ENV.zip beside ENV/vecnormalize.pkl.
    let zoo = tmp.path().join("zoo");
    std::fs::create_dir_all(zoo.join("Pendulum-v1")).unwrap();
    std::fs::copy(fx.join("sac_untrained.zip"), zoo.join("Pendulum-v1.zip")).unwrap();
    std::fs::write(zoo.join("Pendulum-v1/vecnormalize.pkl"), b"stats").unwrap();
    assert!(refused(&zoo.join("Pendulum-v1.zip"), "Pendulum-v1").contains("VecNormalize statistics"));
    // An existing checkpoint is never overwritten.
    import(&fx.join("sac_untrained.zip"), "Pendulum-v1", &out);
    let before = std::fs::read(out.join("agent.safetensors")).unwrap();
    let e = fails(&[
        "import",
        "--sb3",
        fx.join("sac_untrained.zip").to_str().unwrap(),
        "--env",
        "Pendulum-v1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(e.contains("already exists"), "{e}");
    assert_eq!(std::fs::read(out.join("agent.safetensors")).unwrap(), before);
}
