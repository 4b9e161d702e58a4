//! Exact resume (`--save-replay-buffer`, trainer/run_state.rs): a run stopped mid-episode by
//! its stop flag at step k and continued from checkpoints/step_k's sidecar ends with the same
//! final checkpoint as an uninterrupted run, tensors bit for bit, config equal but for the
//! times, and the same logs (monitor.csv, evaluations.csv, prototype_events.jsonl; rows a run
//! killed after its last sidecar would have written past it are dropped). SAC and
//! ProtoSAC (its warm-up end and a replacement on each side of the stop) on Pendulum-v1, and
//! SAC with gSDE on MountainCarContinuous-v0 (the noise matrix kept between resamples).

use crate::common::torch_rng;
use inspector_core::checkpoint::{self, Algo, CheckpointConfig, TensorMap};
use inspector_core::hyperparams::{ProtoHyperparams, SacHyperparams};
use inspector_core::train::trainer::{sidecar_path, StateOptions};
use inspector_core::train::{train, TrainCallback, TrainOptions, TrainProgress};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Sets the run's stop flag once step `at` is done (the loop stops before the next one), as
/// Ctrl-C or SIGTERM would.
struct StopAt {
    at: u64,
    stop: Arc<AtomicBool>,
}

impl TrainCallback for StopAt {
    fn on_step(&mut self, p: &TrainProgress) {
        if p.step == self.at {
            self.stop.store(true, Ordering::SeqCst);
        }
    }
}

fn options(
    env: &str,
    algo: Algo,
    dir: PathBuf,
    hp: SacHyperparams,
    proto: ProtoHyperparams,
    steps: usize,
) -> TrainOptions {
    TrainOptions {
        steps,
        seed: 3,
        checkpoint_every: 100,
        eval_freq: 200,
        eval_episodes: 1,
        state: StateOptions { every_checkpoint: true, ..StateOptions::default() },
        ..TrainOptions::new(env, algo, dir, hp, proto)
    }
}

/// The uninterrupted run into `a`; the same run stopped after step `k` into `b`, then
/// continued from step k's sidecar. Returns the stopped run's step and both final models.
fn run_pair(make: &dyn Fn(PathBuf) -> TrainOptions, k: u64, root: &Path) -> (PathBuf, PathBuf) {
    let whole = make(root.join("a"));
    let s = train(&whole, &mut ()).unwrap();
    assert_eq!(s.steps, whole.steps as u64);

    let first = make(root.join("b"));
    let mut stop_at = StopAt { at: k, stop: first.stop.clone() };
    let s = train(&first, &mut stop_at).unwrap();
    assert!(s.stopped_early && s.steps == k, "stopped at {}", s.steps);
    let ckpt = root.join(format!("b/checkpoints/step_{k}.safetensors"));
    assert!(sidecar_path(&ckpt).exists(), "the stop writes step {k}'s sidecar");
    assert!(!root.join("b/finished.json").exists(), "a stopped run is not finished");
    // What a run killed hard after its last sidecar would have left: rows past step k. The
    // continuation drops them (the logs are compared with the whole run's below).
    let append = |name: &str, line: &str| {
        let path = root.join("b").join(name);
        // A log the run writes with a header (evaluations.csv) only where it wrote one.
        if !path.exists() && name == "evaluations.csv" {
            return;
        }
        let mut text = std::fs::read_to_string(&path).unwrap_or_default();
        text.push_str(line);
        std::fs::write(&path, text).unwrap();
    };
    append("monitor.csv", "-1.0,7,0.5\n");
    append("evaluations.csv", &format!("{},-1,0,1,0.5,0.1,-1,7\n", k + 1));
    append(
        "prototype_events.jsonl",
        &format!("{{\"event\":\"prototypes_projected\",\"step\":{},\"changes\":[]}}\n", k + 1),
    );
    // The continuation: `steps` is ignored, the sidecar holds the run's target.
    let second = TrainOptions { resume: Some(ckpt), steps: 1, ..make(root.join("b")) };
    let s = train(&second, &mut ()).unwrap();
    assert!(!s.stopped_early && s.steps == whole.steps as u64, "ended at {}", s.steps);
    (root.join("a"), root.join("b"))
}

/// Both directories hold the same final model (bit for bit; config but the times) and logs.
fn assert_same_run(a: &Path, b: &Path) {
    let (ca, ta) = checkpoint::load(&a.join("agent.safetensors")).unwrap();
    let (cb, tb) = checkpoint::load(&b.join("agent.safetensors")).unwrap();
    assert_eq!(untimed(ca), untimed(cb), "configs differ");
    assert_same_tensors(&ta, &tb);
    for log in ["monitor.csv", "evaluations.csv", "prototype_events.jsonl"] {
        let read = |d: &Path| std::fs::read_to_string(d.join(log)).unwrap_or_default();
        // Times differ between runs: compare what is not a time.
        let strip = |t: String| -> Vec<String> {
            t.lines()
                .map(|l| match log {
                    "monitor.csv" => l.rsplit_once(',').map_or(l, |(head, _)| head).to_string(),
                    "evaluations.csv" => {
                        let f: Vec<&str> = l.split(',').collect();
                        [&f[..4], &f[6..]].concat().join(",")
                    }
                    _ => l.to_string(),
                })
                .collect()
        };
        assert_eq!(strip(read(a)), strip(read(b)), "{log} differs");
    }
    let finished: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(b.join("finished.json")).unwrap()).unwrap();
    assert_eq!(finished["step"], finished["target_steps"]);
}

fn untimed(c: CheckpointConfig) -> CheckpointConfig {
    CheckpointConfig { train_seconds: None, train_cpu: None, ..c }
}

fn assert_same_tensors(a: &TensorMap, b: &TensorMap) {
    let mut names: Vec<&String> = a.tensors.keys().collect();
    names.sort();
    let mut other: Vec<&String> = b.tensors.keys().collect();
    other.sort();
    assert_eq!(names, other, "tensor names differ");
    for name in names {
        let (x, y) = (&a.tensors[name], &b.tensors[name]);
        // NaN marks an unset source state: equal NaNs count as equal.
        assert!(x.equal_nan(y), "tensor `{name}` differs after the resume");
    }
}

trait EqualNan {
    fn equal_nan(&self, other: &tch::Tensor) -> bool;
}

impl EqualNan for tch::Tensor {
    fn equal_nan(&self, other: &tch::Tensor) -> bool {
        self.size() == other.size()
            && self.nan_to_num(0.0, None, None).equal(&other.nan_to_num(0.0, None, None))
            && self.isnan().equal(&other.isnan())
    }
}

#[test]
fn sac_resumed_mid_episode_equals_the_uninterrupted_run() {
    let _torch = torch_rng();
    let dir = tempfile::tempdir().unwrap();
    let hp = SacHyperparams {
        net_arch: vec![32, 32],
        batch_size: 32,
        learning_starts: 100,
        ..SacHyperparams::for_env_algo("Pendulum-v1", Algo::Sac)
    };
    let make =
        |d: PathBuf| options("Pendulum-v1", Algo::Sac, d, hp.clone(), ProtoHyperparams::default(), 500);
    // Step 250: mid-episode (Pendulum's episodes are 200 steps), between checkpoints.
    let (a, b) = run_pair(&make, 250, dir.path());
    assert_same_run(&a, &b);
}

#[test]
fn protosac_resumed_mid_episode_equals_the_uninterrupted_run() {
    let _torch = torch_rng();
    let dir = tempfile::tempdir().unwrap();
    let hp = SacHyperparams {
        net_arch: vec![32, 32],
        batch_size: 32,
        learning_starts: 100,
        ..SacHyperparams::for_env_algo("Pendulum-v1", Algo::ProtoSac)
    };
    // The warm-up ends at step 150 and prototypes are replaced after every episode: at 200
    // and 400 before the stop at 450, at 600 after it.
    let proto = ProtoHyperparams {
        n_prototypes: 6,
        encoder_arch: vec![32],
        latent_dim: 8,
        action_latent_dim: 4,
        warmup_updates: 50,
        replace_every_episodes: 1,
        candidate_pool: 64,
        ..ProtoHyperparams::default()
    };
    let make = |d: PathBuf| options("Pendulum-v1", Algo::ProtoSac, d, hp.clone(), proto.clone(), 650);
    let (a, b) = run_pair(&make, 450, dir.path());
    assert_same_run(&a, &b);
    let events = std::fs::read_to_string(b.join("prototype_events.jsonl")).unwrap();
    let replaced_after = events.lines().filter(|l| l.contains("prototypes_replaced")).count();
    assert!(replaced_after >= 3, "replacements on both sides of the stop: {events}");
    // Stopped at step 3, before the buffer holds 6 states to initialise the prototypes from:
    // the continuation still initialises them (the sidecar's flags), as the whole run did.
    let early = tempfile::tempdir().unwrap();
    let (a, b) = run_pair(&make, 3, early.path());
    assert_same_run(&a, &b);
}

#[test]
fn gsde_resumed_mid_rollout_equals_the_uninterrupted_run() {
    let _torch = torch_rng();
    let dir = tempfile::tempdir().unwrap();
    // MountainCar's defaults: gSDE, train_freq 32 with 32 gradient steps; smaller here.
    let hp = SacHyperparams {
        net_arch: vec![32, 32],
        batch_size: 32,
        learning_starts: 0,
        gradient_steps: 4,
        sde_sample_freq: 8,
        ..SacHyperparams::for_env_algo("MountainCarContinuous-v0", Algo::Sac)
    };
    assert!(hp.use_sde && hp.train_freq == 32);
    let make = |d: PathBuf| TrainOptions {
        eval_episodes: 0,
        ..options("MountainCarContinuous-v0", Algo::Sac, d, hp.clone(), ProtoHyperparams::default(), 300)
    };
    // Step 141: inside a rollout (128..160), after a resample at 136.
    let (a, b) = run_pair(&make, 141, dir.path());
    assert_same_run(&a, &b);
}

/// Bridged envs snapshot through the Gymnasium worker: MuJoCo's `MjData` with np_random and
/// TimeLimit's count (InvertedPendulum-v5), a classic-control env pickled whole
/// (gym:Pendulum-v1). Their resumed runs are exact too.
#[test]
fn bridged_envs_resumed_mid_episode_equal_the_uninterrupted_run() {
    let _torch = torch_rng();
    for (env, k) in [("InvertedPendulum-v5", 130), ("gym:Pendulum-v1", 250)] {
        let dir = tempfile::tempdir().unwrap();
        let hp = SacHyperparams {
            net_arch: vec![32, 32],
            batch_size: 32,
            learning_starts: 100,
            ..SacHyperparams::for_env_algo(env, Algo::Sac)
        };
        let make = |d: PathBuf| TrainOptions {
            eval_episodes: 0,
            ..options(env, Algo::Sac, d, hp.clone(), ProtoHyperparams::default(), 300)
        };
        let (a, b) = run_pair(&make, k, dir.path());
        assert_same_run(&a, &b);
    }
}
