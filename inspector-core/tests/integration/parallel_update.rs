//! The two-thread updates (inspector-core `train/two_thread.rs`, used by
//! `train/sac/parallel_update.rs` and `train/protosac/parallel_update.rs`) against the autograd
//! updates: from the same weights, on the same batches, with the same noise, they must keep the
//! same parameters, optimiser moments, α and losses; and one thread must give exactly what two
//! give.
//! Parameters are compared by their change since the start, relative to the size of that
//! change (a target network moves by only τ·(θ − θ̄) per step, far below the weights' own
//! size), and both Adam moments after every step.
//! The tests seed torch's global generator, so they hold `common::torch_rng` while they run.

use crate::common::torch_rng;
use inspector_core::checkpoint::TensorMap;
use inspector_core::hyperparams::{ProtoHyperparams, SacHyperparams};
use inspector_core::train::{Agent, ProtoSacAgent, ReplayBuffer, SacAgent, UpdateStats};
use rand::{Rng, SeedableRng};
use tch::{Device, Tensor};

fn buffer(obs_dim: usize, act_dim: usize, n: usize, rng: &mut impl Rng) -> ReplayBuffer {
    let mut rb = ReplayBuffer::new(n, obs_dim, act_dim);
    for k in 0..n {
        let o: Vec<f32> = (0..obs_dim).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let next: Vec<f32> = (0..obs_dim).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let a: Vec<f32> = (0..act_dim).map(|_| rng.gen_range(-1.0..1.0)).collect();
        rb.add(&o, &next, &a, rng.gen_range(-10.0..0.0), k % 7 == 0, k as u64);
    }
    rb
}

/// Element-wise |x − y| ≤ 1e-3·|y| + 1e-5·max|y| for both optimisers' moments (the first is a
/// running mean of the gradients, the second of their squares), and equal step counts.
fn assert_moments_close(a: &SacAgent, b: &SacAgent, step: i64) {
    // The actor's, the critic's and log α's optimisers, two moments and a step count each.
    assert_state_moments_close(&a.state_dict(), &b.state_dict(), 9, step);
}

/// The two updates' losses and coefficients agree to 1e-4 (relative): SAC's, and ProtoSAC's
/// L_τ, L_orth, L_ent where both report them.
fn assert_stats_close(fast: &UpdateStats, reference: &UpdateStats, step: i64) {
    let mut pairs = vec![
        ("critic loss", fast.critic_loss, reference.critic_loss),
        ("actor loss", fast.actor_loss, reference.actor_loss),
        ("α", fast.ent_coef, reference.ent_coef),
        ("entropy", fast.entropy, reference.entropy),
    ];
    for (name, x, y) in [
        ("L_τ", fast.tau_loss, reference.tau_loss),
        ("L_orth", fast.orth_loss, reference.orth_loss),
        ("L_ent", fast.ent_loss, reference.ent_loss),
    ] {
        assert_eq!(x.is_some(), y.is_some(), "step {step}: {name} reported by one update only");
        if let (Some(x), Some(y)) = (x, y) {
            pairs.push((name, x, y));
        }
    }
    for (name, x, y) in pairs {
        assert!((x - y).abs() <= 1e-4 * (1.0 + y.abs()), "step {step}: {name} {x} vs {y}");
    }
}

/// [`assert_moments_close`] on two state dicts with `count` optimiser tensors.
fn assert_state_moments_close(a: &[(String, Tensor)], b: &[(String, Tensor)], count: usize, step: i64) {
    let moments = |sd: &[(String, Tensor)]| -> Vec<(String, Tensor)> {
        sd.iter()
            .filter(|(n, _)| n.starts_with("optimizer."))
            .map(|(n, t)| (n.clone(), t.shallow_clone()))
            .collect()
    };
    let (ma, mb) = (moments(a), moments(b));
    assert_eq!(ma.len(), count, "optimiser tensors");
    for ((name, x), (_, y)) in ma.iter().zip(&mb) {
        if name.ends_with(".step") {
            assert!(x.equal(y), "step {step}: {name}");
            continue;
        }
        let tolerance = y.abs() * 1e-3 + y.abs().max().double_value(&[]) * 1e-5;
        let worst = ((x - y).abs() - tolerance).max().double_value(&[]);
        assert!(worst <= 0.0, "step {step}: {name}: moments differ beyond tolerance by {worst}");
    }
}

/// Per tensor: |(x − x₀) − (y − x₀)| ≤ rel·max|y − x₀| + float32 rounding of x₀, and every
/// tensor moved.
fn assert_changes_close(
    initial: &[(String, Tensor)],
    x: &[(String, Tensor)],
    y: &[(String, Tensor)],
    rel: f64,
) {
    assert_eq!((x.len(), y.len()), (initial.len(), initial.len()));
    for (((name, x0), (_, x)), (_, y)) in initial.iter().zip(x).zip(y) {
        let (dx, dy) = (x - x0, y - x0);
        let scale = dy.abs().max().double_value(&[]);
        let rounding = 2.0 * f64::from(f32::EPSILON) * x0.abs().max().double_value(&[]).max(1.0);
        let err = (&dx - &dy).abs().max().double_value(&[]);
        assert!(scale > 0.0 || name.ends_with(".step"), "{name} did not move");
        assert!(err <= rel * scale + rounding, "{name}: change differs by {err:.3e} (its size {scale:.3e})");
    }
}

#[test]
fn parallel_update_matches_autograd() {
    let _torch = torch_rng();
    // Polyak every second step, so both branches of the target update run; τ = 0.1 (SB3: 0.005)
    // so that the targets move well above float32 rounding.
    let hp = SacHyperparams {
        net_arch: vec![64, 64],
        batch_size: 32,
        target_update_interval: 2,
        tau: 0.1,
        ..SacHyperparams::default()
    };
    let agent = |parallel: bool| {
        tch::manual_seed(11);
        let mut a = SacAgent::new(3, 2, &hp, None, Device::Cpu).unwrap();
        a.set_parallel_update(parallel);
        a
    };
    let (mut fast, mut reference) = (agent(true), agent(false));
    assert!(fast.uses_parallel_update() && !reference.uses_parallel_update());
    // Copies: some state-dict tensors are views of the live parameters.
    let initial: Vec<(String, Tensor)> =
        reference.state_dict().iter().map(|(n, t)| (n.clone(), t.copy())).collect();

    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
    let rb = buffer(3, 2, 500, &mut rng);
    for step in 0..6 {
        let batch = rb.sample(32, &mut rng, Device::Cpu);
        tch::manual_seed(100 + step);
        let s_fast = fast.update(&batch);
        tch::manual_seed(100 + step);
        let s_ref = reference.update(&batch);
        assert_stats_close(&s_fast, &s_ref, step);
        // The moments are the gradients' running means, compared element by element after
        // every step (Adam's normalised steps would hide a wrong scale).
        assert_moments_close(&fast, &reference, step);
    }
    let (sd_fast, sd_ref) = (fast.state_dict(), reference.state_dict());
    assert_changes_close(&initial, &sd_fast, &sd_ref, 1e-3);
    // Update 7 is not a multiple of the interval: both leave the targets bit for bit as they are.
    let targets = |sd: &[(String, Tensor)]| -> Vec<Tensor> {
        sd.iter().filter(|(n, _)| n.starts_with("critic_target.")).map(|(_, t)| t.copy()).collect()
    };
    let before = targets(&sd_fast);
    let batch = rb.sample(32, &mut rng, Device::Cpu);
    tch::manual_seed(99);
    fast.update(&batch);
    tch::manual_seed(99);
    reference.update(&batch);
    for (a, b) in before.iter().zip(targets(&fast.state_dict())) {
        assert!(a.equal(&b), "the targets moved on update 7 (interval 2)");
    }
    assert_moments_close(&fast, &reference, 6);
    let sd_fast = fast.state_dict();

    // Loading a state (as `--resume` does) into a fresh agent: the two-thread update trains
    // the loaded parameters, so it continues exactly as the original agent does.
    let mut resumed = SacAgent::new(3, 2, &hp, None, Device::Cpu).unwrap();
    let tensors = sd_fast.iter().map(|(n, t)| (n.clone(), t.copy())).collect();
    resumed.load_state_dict(&TensorMap { path: "state".into(), tensors }).unwrap();
    resumed.n_updates = fast.n_updates;
    let batch = rb.sample(32, &mut rng, Device::Cpu);
    tch::manual_seed(7);
    fast.update(&batch);
    tch::manual_seed(7);
    resumed.update(&batch);
    // Checkpoints hold log α and its Adam moments exactly too (float32, as SB3's).
    for ((name, x), (_, y)) in fast.state_dict().iter().zip(&resumed.state_dict()) {
        assert!(x.equal(y), "{name}: a resumed agent diverges");
    }
}

#[test]
fn one_thread_equals_two() {
    let _torch = torch_rng();
    let hp = SacHyperparams { net_arch: vec![32, 32], batch_size: 16, ..SacHyperparams::default() };
    let run = |threads: i32| {
        // The update's pool takes its size from this thread's torch setting.
        tch::set_num_threads(threads);
        tch::manual_seed(4);
        let mut a = SacAgent::new(3, 1, &hp, None, Device::Cpu).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let rb = buffer(3, 1, 100, &mut rng);
        tch::manual_seed(5);
        for _ in 0..3 {
            a.update(&rb.sample(16, &mut rng, Device::Cpu));
        }
        a.state_dict()
    };
    for ((name, x), (_, y)) in run(1).iter().zip(&run(2)) {
        assert!(x.equal(y), "{name} differs between one and two threads");
    }
}

/// Identical twin critics tie on every row: ∂L_π/∂a is shared between them (torch's amin
/// backward), not counted twice. They get identical gradients, so they stay tied.
#[test]
fn tied_critics_share_the_actor_gradient() {
    let _torch = torch_rng();
    let hp = SacHyperparams { net_arch: vec![32, 32], batch_size: 16, ..SacHyperparams::default() };
    tch::manual_seed(21);
    let template = SacAgent::new(3, 1, &hp, None, Device::Cpu).unwrap().state_dict();
    let twin: std::collections::HashMap<String, tch::Tensor> = template
        .iter()
        .map(|(n, t)| {
            let source = n.replace(".qf1.", ".qf0.");
            let t = template.iter().find(|(m, _)| *m == source).map(|(_, t)| t).unwrap_or(t);
            (n.clone(), t.copy())
        })
        .collect();
    let agent = |parallel: bool| {
        let mut a = SacAgent::new(3, 1, &hp, None, Device::Cpu).unwrap();
        let tensors = twin.iter().map(|(n, t)| (n.clone(), t.copy())).collect();
        a.load_state_dict(&TensorMap { path: "twin".into(), tensors }).unwrap();
        a.set_parallel_update(parallel);
        a
    };
    let (mut fast, mut reference) = (agent(true), agent(false));
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let rb = buffer(3, 1, 200, &mut rng);
    for step in 0..3 {
        let batch = rb.sample(16, &mut rng, Device::Cpu);
        tch::manual_seed(300 + step);
        fast.update(&batch);
        tch::manual_seed(300 + step);
        reference.update(&batch);
        assert_moments_close(&fast, &reference, step);
    }
    let sd = fast.state_dict();
    let get = |name: &str| &sd.iter().find(|(n, _)| n == name).unwrap().1;
    assert!(get("critic.qf0.2.weight").equal(get("critic.qf1.2.weight")), "the critics stayed tied");
    let initial: Vec<(String, Tensor)> = agent(false).state_dict();
    assert_changes_close(&initial, &sd, &reference.state_dict(), 1e-3);
}

/// ProtoSAC's small test model: 6 prototypes in an 8-dim latent, 2 warm-up updates.
fn proto_setup() -> (SacHyperparams, ProtoHyperparams) {
    // τ = 0.1 and Polyak every second step, as for SAC above.
    let hp = SacHyperparams {
        net_arch: vec![64, 64],
        batch_size: 32,
        target_update_interval: 2,
        tau: 0.1,
        ..SacHyperparams::default()
    };
    let proto = ProtoHyperparams {
        n_prototypes: 6,
        encoder_arch: vec![32],
        latent_dim: 8,
        action_latent_dim: 4,
        warmup_updates: 2,
        ..ProtoHyperparams::default()
    };
    (hp, proto)
}

/// The checkpoint tensors that training moves (the prototypes' bookkeeping does not).
fn trained_tensors(agent: &ProtoSacAgent) -> Vec<(String, Tensor)> {
    agent
        .state_dict(None)
        .into_iter()
        .filter(|(n, _)| !n.starts_with("actor.source_") && n != "actor.last_replacement_episodes")
        .map(|(n, t)| (n, t.copy()))
        .collect()
}

/// Through the warm-up (τ alone learns) into the actor phase, with the regularisers of eq. 16
/// on and each one off: the two-thread update keeps what autograd computes.
#[test]
fn protosac_parallel_update_matches_autograd() {
    let _torch = torch_rng();
    let (hp, base) = proto_setup();
    for (orth_loss, ent_loss) in [(true, true), (false, true), (true, false)] {
        let proto = ProtoHyperparams { orth_loss, ent_loss, ..base.clone() };
        let agent = |parallel: bool| {
            tch::manual_seed(11);
            let mut a = ProtoSacAgent::new(3, 2, &hp, &proto, None, Device::Cpu).unwrap();
            a.set_parallel_update(parallel);
            a
        };
        let (mut fast, mut reference) = (agent(true), agent(false));
        assert!(fast.uses_parallel_update() && !reference.uses_parallel_update());
        let initial = trained_tensors(&reference);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let rb = buffer(3, 2, 500, &mut rng);
        for step in 0..6 {
            let batch = rb.sample(32, &mut rng, Device::Cpu);
            tch::manual_seed(100 + step);
            let s_fast = fast.update(&batch);
            tch::manual_seed(100 + step);
            let s_ref = reference.update(&batch);
            assert_eq!(s_fast.actor_updated, step >= 2, "step {step}: the warm-up gate");
            assert_eq!(s_fast.actor_updated, s_ref.actor_updated);
            assert!(s_fast.tau_loss.is_some() && s_ref.tau_loss.is_some(), "step {step}: ProtoSAC's losses");
            assert_stats_close(&s_fast, &s_ref, step);
            // Actor, τ̃, critic and log α optimisers: two moments and a step count each.
            assert_state_moments_close(&trained_tensors(&fast), &trained_tensors(&reference), 12, step);
        }
        let what = format!("orth {orth_loss}, ent {ent_loss}");
        let (sd_fast, sd_ref) = (trained_tensors(&fast), trained_tensors(&reference));
        assert!(sd_fast.iter().any(|(n, _)| n == "actor.tau_raw"), "{what}");
        assert_changes_close(&initial, &sd_fast, &sd_ref, 1e-3);
    }
}

#[test]
fn protosac_one_thread_equals_two() {
    let _torch = torch_rng();
    let (hp, proto) = proto_setup();
    let run = |threads: i32| {
        // The update's pool takes its size from the torch setting when the agent is made.
        tch::set_num_threads(threads);
        tch::manual_seed(4);
        let mut a = ProtoSacAgent::new(3, 1, &hp, &proto, None, Device::Cpu).unwrap();
        assert!(a.uses_parallel_update());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let rb = buffer(3, 1, 100, &mut rng);
        tch::manual_seed(5);
        for _ in 0..4 {
            a.update(&rb.sample(32, &mut rng, Device::Cpu));
        }
        trained_tensors(&a)
    };
    for ((name, x), (_, y)) in run(1).iter().zip(&run(2)) {
        assert!(x.equal(y), "{name} differs between one and two threads");
    }
}
