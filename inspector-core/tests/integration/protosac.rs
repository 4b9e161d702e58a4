//! ProtoSAC end to end at tiny scale: the pipeline (not the learning curve). A few hundred
//! steps with a short warm-up and frequent replacement, then the checkpoint contract.

use crate::common::{torch_rng, train_options, values};
use inspector_core::checkpoint;
use inspector_core::checkpoint::Algo;
use inspector_core::eval::{evaluate, Policy, ProtoPolicy};
use inspector_core::explain::model::Activation;
use inspector_core::hyperparams::{ProtoHyperparams, SacHyperparams};
use inspector_core::train::{
    checkpoint_config, train, Agent, AgentEvent, ProtoSacAgent, PrototypeContext, ReplayBuffer, TrainOptions,
};
use rand::SeedableRng;
use tch::{Device, Tensor};

fn small() -> (SacHyperparams, ProtoHyperparams) {
    let hp = SacHyperparams {
        net_arch: vec![32, 32],
        batch_size: 32,
        learning_starts: 100,
        ..SacHyperparams::for_env_algo("Pendulum-v1", Algo::ProtoSac)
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
            PrototypeContext { buffer: &rb, step: k, episodes: 0, episode_ended: false, rng: &mut rng };
        agent.manage_prototypes(&mut ctx);
        if k >= 100 {
            agent.update(&rb.sample(32, &mut rng, Device::Cpu));
        }
    }
    assert!(agent.n_updates > proto.warmup_updates, "the actor phase must have run");
    // Every prototype is a real, encoded replay state at initialisation.
    assert!(agent.source_states.iter().all(|s| s.len() == 3));

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p.safetensors");
    let opts = train_options("Pendulum-v1", Algo::ProtoSac, dir.path(), &hp, &proto);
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
    assert_eq!((enc[0].activation, enc[1].activation), (Activation::Relu, Activation::LayerNormTanh));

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
        steps: 700,
        seed: 1,
        eval_episodes: 2,
        ..TrainOptions::new("Pendulum-v1", Algo::ProtoSac, dir.path().join("run"), hp, proto)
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
    let mut ctx = PrototypeContext { buffer: &rb, step: 200, episodes: 1, episode_ended: false, rng };
    agent.manage_prototypes(&mut ctx);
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
    let opts = train_options("Pendulum-v1", Algo::ProtoSac, dir.path(), &hp, &proto);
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

/// τ̃ = softplus⁻¹(τ).
fn set_tau(agent: &mut ProtoSacAgent, tau: &[f32]) {
    let raw: Vec<f32> = tau.iter().map(|&t| (t.exp() - 1.0).ln()).collect();
    tch::no_grad(|| agent.actor.tau_raw.shallow_clone().copy_(&Tensor::from_slice(&raw)));
}

/// Eq. 8 in f64, written out: sim(z, p) = ln((‖z − p‖ + 1) / (‖z − p‖ + ε)).
fn sim(z: &[f64], p: &[f64], eps: f64) -> f64 {
    let d = z.iter().zip(p).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
    ((d + 1.0) / (d + eps)).ln()
}

fn rows(t: &Tensor) -> Vec<Vec<f64>> {
    let w = t.size()[1] as usize;
    values(t).chunks(w).map(|r| r.iter().map(|&v| f64::from(v)).collect()).collect()
}

/// Replacement with crafted τ: the rows below the 0.5-quantile are replaced, in index order, by
/// the replay states eq. 12 picks greedily against the kept prototypes; each new prototype is
/// its state's latent, with the μ, σ the mixture (eq. 10–11) gave that latent just before, and
/// a τ drawn from `tau_init`; the kept rows do not change at all.
#[test]
fn replacement_replaces_the_low_tau_rows_with_the_least_similar_states() {
    let _torch = torch_rng();
    tch::manual_seed(5);
    let (hp, mut proto) = small();
    proto.replace_every_episodes = 2;
    let mut agent = ProtoSacAgent::new(3, 1, &hp, &proto, None, Device::Cpu).unwrap();
    // 60 rows, fewer than the candidate pool (64): the pool is the whole buffer, in row order.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
    let mut rb = ReplayBuffer::new(100, 3, 1);
    for k in 0..60u64 {
        let o: Vec<f32> = (0..3).map(|_| rand::Rng::gen_range(&mut rng, -1.0..1.0)).collect();
        rb.add(&o, &o, &[0.0], -1.0, false, 1000 + k);
    }
    let maintain = |agent: &mut ProtoSacAgent, episodes: u64, ended: bool, rng: &mut _| {
        let mut ctx = PrototypeContext { buffer: &rb, step: 60, episodes, episode_ended: ended, rng };
        agent.manage_prototypes(&mut ctx)
    };
    assert_eq!(maintain(&mut agent, 0, false, &mut rng).len(), 1, "initialised at the start");
    agent.n_updates = proto.warmup_updates;
    assert_eq!(maintain(&mut agent, 1, false, &mut rng).len(), 1, "initialised after the warm-up");
    set_tau(&mut agent, &[0.9, 0.1, 0.8, 0.2, 0.7, 0.3]);
    let opts = (tch::Kind::Float, Device::Cpu);
    tch::no_grad(|| {
        agent.actor.mu.shallow_clone().copy_(&(Tensor::randn([6, 1], opts) * 0.5));
        agent.actor.log_sigma.shallow_clone().copy_(&(Tensor::randn([6, 1], opts) * 0.3 - 0.5));
    });
    let old_p = rows(&agent.actor.prototypes);
    let old_tau = values(&agent.actor.tau());
    let (old_mu, old_sigma) = (values(&agent.actor.mu), values(&agent.actor.sigma()));
    let old_sources = agent.source_states.clone();

    // Every 2 episodes after the warm-up's end at episode 1: not at 2, at 3.
    assert!(maintain(&mut agent, 2, true, &mut rng).is_empty(), "replaced one episode early");
    let events = maintain(&mut agent, 3, true, &mut rng);
    let [AgentEvent::PrototypesReplaced { tau_threshold, changes, episodes, .. }] = events.as_slice() else {
        panic!("one replacement expected: {events:?}");
    };
    assert_eq!(*episodes, 3);
    assert!((tau_threshold - 0.5).abs() < 1e-6, "threshold {tau_threshold}");
    let replaced: Vec<usize> = changes.iter().map(|c| c.index).collect();
    assert_eq!(replaced, vec![1, 3, 5], "the rows with τ below the median");

    // Eq. 12, greedy, against the kept prototypes, over every buffer row.
    let eps = proto.sim_eps;
    let pool = rows(&agent.encode(&rb.observations(&(0..60).collect::<Vec<_>>(), Device::Cpu)));
    let mut set: Vec<Vec<f64>> = [0, 2, 4].iter().map(|&i| old_p[i].clone()).collect();
    let mut expected_rows = Vec::new();
    for _ in 0..3 {
        let score = |j: usize| set.iter().map(|p| sim(&pool[j], p, eps)).sum::<f64>();
        let j = (0..60).filter(|j| !expected_rows.contains(j)).min_by(|&a, &b| score(a).total_cmp(&score(b)));
        let j = j.unwrap();
        expected_rows.push(j);
        set.push(pool[j].clone());
    }
    let (new_p, new_tau) = (rows(&agent.actor.prototypes), values(&agent.actor.tau()));
    let (new_mu, new_sigma) = (values(&agent.actor.mu), values(&agent.actor.sigma()));
    for (c, &row) in changes.iter().zip(&expected_rows) {
        let i = c.index;
        assert_eq!(c.new_source_state, rb.observation(row).to_vec(), "prototype {i}: eq. 12 picks row {row}");
        assert_eq!((c.new_source_step, agent.source_steps[i]), (1000 + row as u64, 1000 + row as u64));
        assert_eq!(c.old_source_state.as_ref(), Some(&old_sources[i]));
        assert_eq!(agent.source_states[i], c.new_source_state);
        let z = &pool[row];
        assert!(new_p[i].iter().zip(z).all(|(a, b)| (a - b).abs() < 1e-6), "p_{i} is f_s of its state");
        // Eq. 10–11 with the prototypes, τ, μ, σ of before the replacement.
        let logits: Vec<f64> = (0..6).map(|n| f64::from(old_tau[n]) * sim(z, &old_p[n], eps)).collect();
        let m = logits.iter().cloned().fold(f64::MIN, f64::max);
        let w: Vec<f64> = logits.iter().map(|l| (l - m).exp()).collect();
        let total: f64 = w.iter().sum();
        let mu: f64 = (0..6).map(|n| w[n] / total * f64::from(old_mu[n])).sum();
        let sigma: f64 = (0..6).map(|n| w[n] / total * f64::from(old_sigma[n])).sum();
        assert!((f64::from(new_mu[i]) - mu).abs() < 1e-5, "μ_{i} {} vs the mixture's {mu}", new_mu[i]);
        assert!(
            (f64::from(new_sigma[i]) - sigma).abs() < 1e-5,
            "σ_{i} {} vs the mixture's {sigma}",
            new_sigma[i]
        );
        let [lo, hi] = proto.tau_init;
        assert!((lo as f32..=hi as f32).contains(&new_tau[i]), "τ_{i} = {} outside tau_init", new_tau[i]);
    }
    for i in [0, 2, 4] {
        assert_eq!(new_p[i], old_p[i], "kept prototype {i} moved");
        assert_eq!(
            (new_tau[i], new_mu[i], new_sigma[i]),
            (old_tau[i], old_mu[i], old_sigma[i]),
            "kept row {i}"
        );
        assert_eq!(agent.source_states[i], old_sources[i]);
    }
}

/// What a resumed agent is compared on: its whole state, bit for bit, and the events it logs.
fn drive(
    agent: &mut ProtoSacAgent,
    rb: &ReplayBuffer,
    rng: &mut rand_chacha::ChaCha8Rng,
    steps: std::ops::Range<u64>,
) -> Vec<String> {
    let mut log = Vec::new();
    for k in steps {
        // Torch's generator (the policy's noise, a new prototype's τ) seeded per step, as the
        // ChaCha generator is carried over: the RNG states a real resume does not restore.
        tch::manual_seed(10_000 + k as i64);
        agent.update(&rb.sample(32, rng, Device::Cpu));
        let episodes = (k + 1) / 20;
        let ended = (k + 1) % 20 == 0;
        let mut ctx = PrototypeContext { buffer: rb, step: k, episodes, episode_ended: ended, rng };
        for e in agent.manage_prototypes(&mut ctx) {
            log.push(format!("step {k}: {}", serde_json::to_string(&e).unwrap()));
        }
    }
    log
}

/// `--resume` of a ProtoSAC checkpoint: an agent restored from the file continues exactly as
/// the uninterrupted one, replacement schedule included (`last_replacement_episodes` is in the
/// file). Episodes of 20 steps, replacement every 2: at episode 2 (step 39), the checkpoint at
/// step 50, the next replacement at episode 4 (step 79), not at the first episode end after
/// the resume. With a fixed α and with a learned one (the checkpoint holds log α and its Adam
/// moments exactly) the whole state and the event log stay bit for bit equal.
#[test]
fn resumed_protosac_continues_as_the_uninterrupted_run() {
    let _torch = torch_rng();
    for fixed_alpha in [true, false] {
        let (mut hp, mut proto) = small();
        if fixed_alpha {
            hp.ent_coef = inspector_core::hyperparams::EntCoef::Fixed { value: 0.1 };
        }
        proto.warmup_updates = 15;
        proto.replace_every_episodes = 2;
        tch::manual_seed(6);
        let mut probe = ProtoSacAgent::new(3, 1, &hp, &proto, None, Device::Cpu).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(6);
        let rb = warm_buffer(&mut probe, &mut rng);
        let fresh = |seed: i64| {
            tch::manual_seed(seed);
            ProtoSacAgent::new(3, 1, &hp, &proto, None, Device::Cpu).unwrap()
        };
        let mut whole = fresh(7);
        let mut whole_rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let whole_log = drive(&mut whole, &rb, &mut whole_rng, 0..100);

        let mut first = fresh(7);
        let mut run_rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let mut log = drive(&mut first, &rb, &mut run_rng, 0..50);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("step_50.safetensors");
        let env = inspector_core::envs::make_env("Pendulum-v1").unwrap();
        let opts = train_options("Pendulum-v1", Algo::ProtoSac, dir.path(), &hp, &proto);
        let config = checkpoint_config(&opts, &first, env.observation_space(), env.action_space(), 50, 2);
        checkpoint::save(&path, &first.state_dict(Some(&rb)), &config).unwrap();
        drop(first);
        // As `train --resume` does: a new agent (another seed), the file's tensors and counters.
        let (cfg, tensors) = checkpoint::load(&path).unwrap();
        let mut resumed = fresh(8);
        resumed.load_state_dict(&tensors).unwrap();
        resumed.set_n_updates(cfg.updates);
        log.extend(drive(&mut resumed, &rb, &mut run_rng, 50..100));

        // "step k: {"event":"…","step":…, …}" → "step k: …" with the event's kind.
        let kinds_and_steps = |log: &[String]| -> Vec<String> {
            log.iter().map(|l| l.split(",\"").next().unwrap().to_string()).collect()
        };
        let replaced_at: Vec<&String> =
            whole_log.iter().filter(|l| l.contains("prototypes_replaced")).collect();
        assert!(replaced_at.len() == 2 && replaced_at[1].starts_with("step 79:"), "{whole_log:#?}");
        assert_eq!(kinds_and_steps(&log), kinds_and_steps(&whole_log), "the replacement schedule");
        assert_eq!(log, whole_log, "the resumed run logs other prototype events (fixed α: {fixed_alpha})");
        let (a, b) = (whole.state_dict(None), resumed.state_dict(None));
        assert_eq!(a.len(), b.len());
        for ((name, x), (_, y)) in a.iter().zip(&b) {
            assert!(x.equal(y), "{name} differs from the uninterrupted run's (fixed α: {fixed_alpha})");
        }
    }
}
