//! ProtoSAC end to end at tiny scale: the pipeline (not the learning curve). A few hundred
//! steps with a short warm-up and frequent replacement, then the checkpoint contract.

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
    tch::manual_seed(0);
    let (hp, proto) = small();
    let mut agent = ProtoSacAgent::new(3, 1, &hp, &proto, None, Device::Cpu).unwrap();
    let mut rb = ReplayBuffer::new(1000, 3, 1);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let mut env = inspector_core::envs::make_env("Pendulum-v1").unwrap();
    let mut obs = env.reset(Some(0));
    for k in 0..300u64 {
        let a = [((k as f32) * 0.1).sin()];
        let s = env.step(&[a[0] * 2.0]);
        rb.add(&obs, &s.obs, &a, s.reward, s.terminated, k);
        obs = if s.truncated { env.reset(None) } else { s.obs };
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
    let opts = TrainOptions {
        env_id: "Pendulum-v1".into(),
        algo: "protosac".into(),
        steps: 0,
        seed: 0,
        out_dir: dir.path().into(),
        hyperparams: hp.clone(),
        proto: proto.clone(),
        device: Device::Cpu,
        checkpoint_every: 0,
        eval_freq: 0,
        eval_episodes: 0,
        resume: None,
        stop: Arc::new(AtomicBool::new(false)),
        record: RecordSpec::none(),
    };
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
