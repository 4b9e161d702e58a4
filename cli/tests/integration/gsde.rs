//! gSDE end to end (MountainCarContinuous-v0's default, paper Table 4), for SAC and ProtoSAC
//! through the real `protosac` binary: a tiny run, scripts/numpy_policy.py recomputing its
//! deterministic actions (for SAC on states where SB3's `clip_mean` at ±2 decides the action),
//! and `--resume`: the checkpoint's networks, gSDE log std and Adam state carried over bit for
//! bit until the first update, the update and optimiser step counts continuing, and the
//! continued model still matching NumPy. Also: SAC's two-thread update does not apply to gSDE,
//! so those agents take the autograd update.

use crate::common::{close, ok, script, venv_command};
use inspector_core::checkpoint::{self, CheckpointConfig, TensorMap};
use inspector_core::train::SacAgent;
use std::path::Path;
use tch::{Device, Tensor};

/// SB3's `clip_mean` of the gSDE actor (Hardtanh(−2, 2) after the mean layer).
const CLIP_MEAN: f64 = 2.0;

/// `protosac train` on MountainCar with gSDE from its defaults; 4 gradient steps per 32-step
/// rollout (`train_freq` 32, the default), so a fresh run of 256 steps makes 8 × 4 updates.
fn train(out: &Path, algo: &str, steps: &str, extra: &[&str]) -> String {
    #[rustfmt::skip]
    let mut args = vec![
        "train", "--env", "MountainCarContinuous-v0", "--algo", algo, "--steps", steps, "--seed", "2",
        "--out", out.to_str().unwrap(), "--eval-episodes", "0", "--record", "none",
        "--hp", "batch_size=32", "--hp", "gradient_steps=4", "--hp", "policy_kwargs=dict(net_arch=[32, 32])",
    ];
    if algo == "protosac" {
        #[rustfmt::skip]
        args.extend(["--prototypes", "4", "--hp", "warmup_updates=16", "--hp", "encoder_arch=[16]",
                     "--hp", "latent_dim=8"]);
    }
    args.extend_from_slice(extra);
    ok(&args)
}

fn values(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(t.to_device(Device::Cpu).flatten(0, -1)).unwrap()
}

/// The Adam step count `optimizer.{group}.step` of a checkpoint.
fn adam_steps(t: &TensorMap, group: &str) -> f64 {
    t.get(&format!("optimizer.{group}.step")).unwrap().double_value(&[0])
}

/// The gSDE log std of the checkpoint's actor (SAC: `actor.log_std` [H, 1]; ProtoSAC:
/// `actor.sde_log_std` over the latent, [latent, 1]; `full_std` with one action dimension).
fn log_std_name(algo: &str) -> &'static str {
    if algo == "sac" {
        "actor.log_std"
    } else {
        "actor.sde_log_std"
    }
}

/// Observations from inside the env's box out to 500× its position range: far out, a ReLU
/// actor's mean grows linearly, past the clip.
fn observations() -> Vec<Vec<f32>> {
    let mut obs = vec![vec![-0.5, 0.0], vec![-1.2, -0.07], vec![0.5, 0.07]];
    for scale in [0.5f32, 5.0, 50.0, 500.0] {
        for k in 0..8 {
            let a = k as f32 * std::f32::consts::FRAC_PI_4;
            obs.push(vec![scale * a.cos(), 0.1 * scale * a.sin()]);
        }
    }
    obs
}

/// scripts/numpy_policy.py's actions for `obs` (env units; one per observation).
fn numpy_actions(model: &Path, obs: &[Vec<f32>], dir: &Path) -> Vec<f64> {
    let file = dir.join("obs.json");
    std::fs::write(&file, serde_json::to_string(obs).unwrap()).unwrap();
    let out = venv_command("python")
        .arg(script("numpy_policy.py"))
        .args([model.to_str().unwrap(), file.to_str().unwrap()])
        .output()
        .expect("run the venv's python");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let actions: Vec<Vec<f64>> = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(actions.len(), obs.len(), "one NumPy action per observation");
    actions
        .iter()
        .map(|a| {
            assert_eq!(a.len(), 1, "MountainCar has one action dimension");
            a[0]
        })
        .collect()
}

/// NumPy against the Rust (tch) policy of `model`, to 1e-5 (MountainCar's action space is
/// [-1, 1], so env units are normalised units). SAC also against an independent
/// recomputation here, which shows that the clip decided some actions.
fn check_numpy(model: &Path, algo: &str, dir: &Path) {
    let obs = observations();
    let numpy = numpy_actions(model, &obs, dir);
    let policy = inspector_core::eval::load_policy(model, Device::Cpu).unwrap();
    let ours = policy.deterministic_actions(&obs.concat(), obs.len());
    let numpy32: Vec<f32> = numpy.iter().map(|a| *a as f32).collect();
    close(&ours, &numpy32, 1e-5, &format!("{algo}: rust vs numpy actions"));
    if algo != "sac" {
        return;
    }
    // The mean layer before the clip: mu(relu(W2 relu(W0 s + b0) + b2)).
    let (_, t) = checkpoint::load(model).unwrap();
    let x = Tensor::from_slice(&obs.concat()).view([obs.len() as i64, 2]);
    let layer = |x: &Tensor, name: &str| {
        x.matmul(&t.get(&format!("{name}.weight")).unwrap().tr()) + t.get(&format!("{name}.bias")).unwrap()
    };
    let h = layer(&layer(&x, "actor.latent_pi.0").relu(), "actor.latent_pi.2").relu();
    let raw: Vec<f64> = values(&layer(&h, "actor.mu")).iter().map(|m| *m as f64).collect();
    assert_eq!(raw.len(), obs.len());
    let clipped = raw.iter().filter(|m| m.abs() > CLIP_MEAN + 0.1).count();
    assert!(clipped > 0, "no state reaches the clip, so it is not tested: means {raw:?}");
    assert!(clipped < raw.len(), "every state is clipped: means {raw:?}");
    for (i, (m, n)) in raw.iter().zip(&numpy).enumerate() {
        let want = m.clamp(-CLIP_MEAN, CLIP_MEAN).tanh();
        assert!((n - want).abs() < 1e-5, "obs {i}: numpy {n}, tanh(clip(mean {m})) = {want}");
        if m.abs() > CLIP_MEAN + 0.1 {
            // tanh(2) ≈ 0.964 against tanh(2.1) ≈ 0.970 and up: the clip shows.
            assert!((n - m.tanh()).abs() > 5e-3, "obs {i}: mean {m} was not clipped ({n})");
        }
    }
}

fn config(path: &Path) -> CheckpointConfig {
    checkpoint::read_config(path).unwrap()
}

fn gsde_train_numpy_resume(algo: &str) {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let stdout = train(&run, algo, "256", &[]);
    assert!(stdout.contains("trained 256 steps"), "{stdout}");
    let model = run.join("agent.safetensors");
    let first = config(&model);
    assert!(first.hyperparams.use_sde, "gSDE is MountainCar's default");
    assert_eq!((first.step, first.updates), (256, 32));
    let (_, t0) = checkpoint::load(&model).unwrap();
    let log_std = values(t0.get(log_std_name(algo)).unwrap());
    assert_eq!(log_std.len(), if algo == "sac" { 32 } else { 8 }, "gSDE log std [H, 1]");
    // It learned: it left log_std_init (the autograd update trains it; the two-thread update
    // has no gSDE parameters).
    let init = first.hyperparams.log_std_init as f32;
    assert!(log_std.iter().any(|v| (v - init).abs() > 1e-5), "gSDE log std never trained: {log_std:?}");
    // Adam steps: SAC's actor and critic every update; ProtoSAC's actor only after the 16
    // warm-up updates, τ and the critic every update.
    let groups: &[(&str, f64)] = if algo == "sac" {
        &[("actor", 32.0), ("critic", 32.0)]
    } else {
        &[("actor", 16.0), ("tau", 32.0), ("critic", 32.0)]
    };
    for (g, n) in groups {
        assert_eq!(adam_steps(&t0, g), *n, "optimizer.{g}.step");
    }
    check_numpy(&model, algo, dir.path());

    // Resume for 96 steps (checkpoint every 16). The replay buffer starts empty, so the first
    // update waits for a batch (32 transitions) at a rollout's end: steps 288, 320, 352, four
    // updates each.
    let m = model.to_str().unwrap().to_string();
    let stdout = train(&run, algo, "96", &["--resume", &m, "--checkpoint-every", "16"]);
    assert!(stdout.contains("trained 352 steps"), "{stdout}");
    // Before the first update (step 272) the model is the checkpoint, bit for bit: networks,
    // the gSDE log std, α and the Adam moments (not what depends on the new replay buffer).
    let early = run.join("checkpoints/step_272.safetensors");
    assert_eq!((config(&early).step, config(&early).updates), (272, 32));
    let (_, t1) = checkpoint::load(&early).unwrap();
    let buffer_dependent = ["actor.source_states", "actor.nearest_states", "actor.drift"];
    let mut compared = 0;
    for (name, tensor) in t0.tensors.iter().filter(|(n, _)| !buffer_dependent.contains(&n.as_str())) {
        let other = t1.get(name).unwrap_or_else(|_| panic!("{name} missing after --resume"));
        assert!(tensor.equal(other), "{name} changed before any update");
        compared += 1;
    }
    assert!(compared >= 10, "only {compared} tensors compared");
    assert!(t1.get(log_std_name(algo)).unwrap().equal(t0.get(log_std_name(algo)).unwrap()));

    // The continued run: 12 more updates and Adam steps, the log std trained on from there.
    let last = config(&model);
    assert_eq!((last.step, last.updates), (352, 44));
    let (_, t2) = checkpoint::load(&model).unwrap();
    for (g, n) in groups {
        assert_eq!(adam_steps(&t2, g), n + 12.0, "optimizer.{g}.step after --resume");
    }
    assert!(!t2.get(log_std_name(algo)).unwrap().equal(t0.get(log_std_name(algo)).unwrap()));
    check_numpy(&model, algo, dir.path());

    if algo == "sac" {
        // The agent these hyperparameters make reports the autograd update under gSDE, and the
        // two-thread one without it (same networks otherwise).
        let agent = SacAgent::new(2, 1, &last.hyperparams, None, Device::Cpu).unwrap();
        assert!(!agent.uses_parallel_update(), "gSDE must fall back to the autograd update");
        let mut plain = last.hyperparams.clone();
        plain.use_sde = false;
        assert!(SacAgent::new(2, 1, &plain, None, Device::Cpu).unwrap().uses_parallel_update());
    }
}

#[test]
fn sac_gsde_train_numpy_resume() {
    gsde_train_numpy_resume("sac");
}

#[test]
fn protosac_gsde_train_numpy_resume() {
    gsde_train_numpy_resume("protosac");
}
