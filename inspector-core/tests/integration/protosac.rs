//! ProtoSAC end to end at tiny scale: the pipeline (not the learning curve). A few hundred
//! steps with a short warm-up and frequent replacement, then the checkpoint contract.

use crate::common::{torch_rng, train_options, values};
use inspector_core::checkpoint;
use inspector_core::eval::{evaluate, Policy, ProtoPolicy};
use inspector_core::hyperparams::{ProtoHyperparams, SacHyperparams};
use inspector_core::record::RecordSpec;
use inspector_core::train::{
    checkpoint_config, train, Agent, MaintainContext, ProtoSacAgent, ReplayBuffer, TrainOptions,
};
use rand::SeedableRng;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use tch::{Device, Tensor};

fn small() -> (SacHyperparams, ProtoHyperparams) {
    let hp = SacHyperparams {
        net_arch: vec![32, 32],
        batch_size: 32,
        learning_starts: 100,
        ..SacHyperparams::for_env_algo("Pendulum-v1", "protosac")
    };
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
    (hp, proto)
}

#[test]
fn interpretable_tensors_reproduce_the_trained_actor() {
    let _torch = torch_rng();
    tch::manual_seed(0);
    let (hp, proto) = small();
    let mut agent = ProtoSacAgent::new(3, 1, &hp, &proto, None, Device::Cpu).unwrap();
    let mut rb = ReplayBuffer::new(1000, 3, 1);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let mut env = inspector_core::envs::make_env("Pendulum-v1").unwrap();
    let mut obs = env.reset(Some(0)).unwrap();
    for k in 0..300u64 {
        let a = [((k as f32) * 0.1).sin()];
        let s = env.step(&[a[0] * 2.0]).unwrap();
        rb.add(&obs, &s.obs, &a, s.reward, s.terminated, k);
        obs = if s.truncated { env.reset(None).unwrap() } else { s.obs };
        let mut ctx =
            MaintainContext { buffer: &rb, step: k, episodes: 0, episode_ended: false, rng: &mut rng };
        agent.maintain(&mut ctx);
        if k >= 100 {
            agent.update(&rb.sample(32, &mut rng, Device::Cpu));
        }
    }
    assert!(agent.n_updates > proto.warmup_updates, "the actor phase must have run");
    // Every prototype is a real, encoded replay state at initialisation.
    assert!(agent.source_states.iter().all(|s| s.len() == 3));

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p.safetensors");
    let opts = train_options("Pendulum-v1", "protosac", dir.path(), &hp, &proto);
    let config = checkpoint_config(&opts, &agent, env.observation_space(), env.action_space(), 300, 1);
    checkpoint::save(&path, &agent.state_dict(Some(&rb)), &config).unwrap();

    let policy = ProtoPolicy::load(&path, Device::Cpu).unwrap();
    let states: Vec<f32> = (0..120).map(|i| ((i as f32) * 0.77).sin() * 3.0).collect();
    let x = Tensor::from_slice(&states).view([40, 3]);
    let want = Vec::<f32>::try_from(agent.act(&x, true).flatten(0, -1)).unwrap();
    let got = policy.deterministic_actions(&states, 40);
    for (g, w) in got.iter().zip(&want) {
        assert!((g - w).abs() < 1e-6, "checkpoint action {g} vs trained actor {w}");
    }
    // The contract's tensors, with their semantics.
    let (_, t) = checkpoint::load(&path).unwrap();
    let tau = Vec::<f32>::try_from(t.get("actor.tau").unwrap()).unwrap();
    assert!(tau.iter().all(|&v| v >= 0.0));
    let sigma = Vec::<f32>::try_from(t.get("actor.sigma").unwrap().flatten(0, -1)).unwrap();
    assert!(sigma.iter().all(|&v| v > 0.0));
    for (name, shape) in [
        ("actor.prototypes", vec![6, 8]),
        ("actor.mu", vec![6, 1]),
        ("encoder.0.weight", vec![32, 3]),
        ("encoder.1.weight", vec![8, 32]),
        ("actor.source_states", vec![6, 3]),
        ("actor.nearest_states", vec![6, 3]),
        ("actor.drift", vec![6]),
    ] {
        assert_eq!(t.get(name).unwrap().size(), shape, "{name}");
    }
    let drift = Vec::<f32>::try_from(t.get("actor.drift").unwrap()).unwrap();
    assert!(drift.iter().all(|d| d.is_finite() && *d >= 0.0));
    assert_eq!(config.sim_eps, Some(1e-4));
    let enc = config.architecture.encoder.unwrap();
    assert_eq!((enc[0].activation.as_str(), enc[1].activation.as_str()), ("relu", "layernorm_tanh"));

    // Restoring a fresh agent from the file gives the same actions.
    let mut other = ProtoSacAgent::new(3, 1, &hp, &proto, None, Device::Cpu).unwrap();
    other.load_state_dict(&t).unwrap();
    let again = Vec::<f32>::try_from(other.act(&x, true).flatten(0, -1)).unwrap();
    assert_eq!(again, want);
}

#[test]
fn training_run_logs_initialisation_and_replacement_and_evaluates() {
    let _torch = torch_rng();
    let dir = tempfile::tempdir().unwrap();
    let (hp, proto) = small();
    let opts = TrainOptions {
        env_id: "Pendulum-v1".into(),
        algo: "protosac".into(),
        steps: 700,
        seed: 1,
        out_dir: dir.path().join("run"),
        hyperparams: hp,
        proto,
        device: Device::Cpu,
        checkpoint_every: 0,
        eval_freq: 0,
        eval_episodes: 2,
        resume: None,
        stop: Arc::new(AtomicBool::new(false)),
        record: RecordSpec::none(),
    };
    let summary = train(&opts, &mut ()).unwrap();
    assert_eq!(summary.steps, 700);
    let eval = summary.eval.unwrap();
    assert_eq!(eval.returns.len(), 2);
    let events = std::fs::read_to_string(dir.path().join("run/prototype_events.jsonl")).unwrap();
    let events: Vec<serde_json::Value> = events.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let kinds: Vec<&str> = events.iter().map(|e| e["event"].as_str().unwrap()).collect();
    assert_eq!(&kinds[..2], &["prototypes_initialised", "prototypes_initialised"], "{kinds:?}");
    assert!(kinds.contains(&"prototypes_replaced"), "{kinds:?}");
    let replaced = events.iter().find(|e| e["event"] == "prototypes_replaced").unwrap();
    let changes = replaced["changes"].as_array().unwrap();
    assert_eq!(changes.len(), 3, "q = 0.5 of 6 prototypes");
    let mut idx: Vec<u64> = changes.iter().map(|c| c["index"].as_u64().unwrap()).collect();
    idx.dedup();
    assert_eq!(idx.len(), 3);
    for c in changes {
        assert_eq!(c["new_source_state"].as_array().unwrap().len(), 3);
        assert!(c["old_source_state"].is_array());
    }
    // The evaluation loads the checkpoint through its interpretable tensors.
    let policy = ProtoPolicy::load(&summary.checkpoint, Device::Cpu).unwrap();
    let again = evaluate(&policy, "Pendulum-v1", 2, 1 + 1_000_000).unwrap();
    assert_eq!(again, eval);
}

/// A replay buffer of Pendulum transitions under a fixed action pattern, and the agent's
/// prototypes initialised on it.
fn warm_buffer(agent: &mut ProtoSacAgent, rng: &mut rand_chacha::ChaCha8Rng) -> ReplayBuffer {
    let mut rb = ReplayBuffer::new(1000, 3, 1);
    let mut env = inspector_core::envs::make_env("Pendulum-v1").unwrap();
    let mut obs = env.reset(Some(0)).unwrap();
    for k in 0..200u64 {
        let a = [((k as f32) * 0.1).sin()];
        let s = env.step(&[a[0] * 2.0]).unwrap();
        rb.add(&obs, &s.obs, &a, s.reward, s.terminated, k);
        obs = if s.truncated { env.reset(None).unwrap() } else { s.obs };
    }
    let mut ctx = MaintainContext { buffer: &rb, step: 200, episodes: 1, episode_ended: false, rng };
    agent.maintain(&mut ctx);
    rb
}


/// The paper's warm-up (section 4): τ learns, the prototypes and Gaussians wait; with
/// `tau_in_warmup = false` τ waits too.
#[test]
fn tau_learns_in_the_warm_up_and_the_rest_of_the_actor_waits() {
    let _torch = torch_rng();
    for tau_in_warmup in [true, false] {
        tch::manual_seed(3);
        let (hp, mut proto) = small();
        proto.tau_in_warmup = tau_in_warmup;
        let mut agent = ProtoSacAgent::new(3, 1, &hp, &proto, None, Device::Cpu).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let rb = warm_buffer(&mut agent, &mut rng);
        let before = (values(&agent.actor.tau()), values(&agent.actor.prototypes), values(&agent.actor.mu));
        for _ in 0..40 {
            let s = agent.update(&rb.sample(32, &mut rng, Device::Cpu));
            assert!(!s.actor_updated, "still in the warm-up");
            assert_eq!(s.tau_loss.is_some(), tau_in_warmup);
        }
        let after = (values(&agent.actor.tau()), values(&agent.actor.prototypes), values(&agent.actor.mu));
        assert_eq!(before.1, after.1, "prototypes moved in the warm-up");
        assert_eq!(before.2, after.2, "μ moved in the warm-up");
        let moved = before.0.iter().zip(&after.0).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
        if tau_in_warmup {
            assert!(moved > 1e-3, "τ did not learn in the warm-up ({moved})");
        } else {
            assert_eq!(moved, 0.0, "τ learned with tau_in_warmup = false");
        }
    }
}

/// `--resume` of a checkpoint written before τ had its own Adam state (its moments inside
/// `optimizer.actor`, after the prototypes) continues the optimiser exactly.
#[test]
fn resume_reads_the_actor_optimiser_of_older_checkpoints() {
    let _torch = torch_rng();
    tch::manual_seed(4);
    let (hp, proto) = small();
    let mut agent = ProtoSacAgent::new(3, 1, &hp, &proto, None, Device::Cpu).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let rb = warm_buffer(&mut agent, &mut rng);
    for _ in 0..60 {
        agent.update(&rb.sample(32, &mut rng, Device::Cpu)); // past the warm-up of 50
    }
    let now: std::collections::HashMap<String, Tensor> = agent.state_dict(None).into_iter().collect();
    let nh = 6 * 8;
    // The old layout: τ̃'s moments spliced in after the prototypes'; no optimizer.tau.
    let mut old: Vec<(String, Tensor)> = Vec::new();
    for (k, v) in &now {
        if k.starts_with("optimizer.tau.") {
            continue;
        }
        let merged = match k.strip_prefix("optimizer.actor.") {
            Some(m @ ("exp_avg" | "exp_avg_sq")) => {
                let tau = &now[&format!("optimizer.tau.{m}")];
                Tensor::cat(&[v.narrow(0, 0, nh), tau.shallow_clone(), v.narrow(0, nh, v.size()[0] - nh)], 0)
            }
            _ => v.shallow_clone(),
        };
        old.push((k.clone(), merged));
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("old.safetensors");
    let env = inspector_core::envs::make_env("Pendulum-v1").unwrap();
    let opts = train_options("Pendulum-v1", "protosac", dir.path(), &hp, &proto);
    let config = checkpoint_config(&opts, &agent, env.observation_space(), env.action_space(), 260, 1);
    checkpoint::save(&path, &old, &config).unwrap();
    let (_, t) = checkpoint::load(&path).unwrap();
    let mut other = ProtoSacAgent::new(3, 1, &hp, &proto, None, Device::Cpu).unwrap();
    other.load_state_dict(&t).unwrap();
    let restored: std::collections::HashMap<String, Tensor> = other.state_dict(None).into_iter().collect();
    for k in [
        "optimizer.actor.exp_avg",
        "optimizer.actor.exp_avg_sq",
        "optimizer.tau.exp_avg",
        "optimizer.tau.exp_avg_sq",
    ] {
        assert!(restored[k].equal(&now[k]), "{k}");
    }
    // One step counter in the old layout: τ stepped with the actor then.
    assert!(restored["optimizer.tau.step"].equal(&now["optimizer.actor.step"]));
}
