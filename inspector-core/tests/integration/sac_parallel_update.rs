//! The two-thread hand-differentiated SAC update (inspector-core
//! `train/sac/parallel_update.rs`) against the autograd update: from the same weights, on the
//! same batches, with the same noise, they must keep the same parameters, optimiser moments,
//! α and losses; and one thread must give exactly what two give.
//! The tests seed torch's global generator, so they hold `common::torch_rng` while they run.

use crate::common::torch_rng;
use inspector_core::checkpoint::TensorMap;
use inspector_core::hyperparams::SacHyperparams;
use inspector_core::train::{ReplayBuffer, SacAgent};
use rand::{Rng, SeedableRng};
use tch::Device;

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

/// Element-wise: |x − y| ≤ 1e-3·|y| + 1e-5·max|y| for both optimisers' first moments.
fn assert_first_moments_close(a: &SacAgent, b: &SacAgent) {
    let moments = |agent: &SacAgent| -> Vec<(String, tch::Tensor)> {
        agent.state_dict().into_iter().filter(|(n, _)| n.ends_with(".exp_avg")).collect()
    };
    let (ma, mb) = (moments(a), moments(b));
    assert_eq!(ma.len(), 2, "an actor and a critic optimiser");
    for ((name, x), (_, y)) in ma.iter().zip(&mb) {
        let tolerance = y.abs() * 1e-3 + y.abs().max().double_value(&[]) * 1e-5;
        let worst = ((x - y).abs() - tolerance).max().double_value(&[]);
        assert!(worst <= 0.0, "{name}: gradients differ beyond tolerance by {worst}");
    }
}

#[test]
fn parallel_update_matches_autograd() {
    let _torch = torch_rng();
    // Polyak every second step, so both branches of the target update run.
    let hp = SacHyperparams {
        net_arch: vec![64, 64],
        batch_size: 32,
        target_update_interval: 2,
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

    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
    let rb = buffer(3, 2, 500, &mut rng);
    for step in 0..6 {
        let batch = rb.sample(32, &mut rng, Device::Cpu);
        tch::manual_seed(100 + step);
        let s_fast = fast.update(&batch);
        tch::manual_seed(100 + step);
        let s_ref = reference.update(&batch);
        for (name, x, y) in [
            ("critic loss", s_fast.critic_loss, s_ref.critic_loss),
            ("actor loss", s_fast.actor_loss, s_ref.actor_loss),
            ("α", s_fast.ent_coef, s_ref.ent_coef),
            ("entropy", s_fast.entropy, s_ref.entropy),
        ] {
            assert!((x - y).abs() <= 1e-4 * (1.0 + y.abs()), "step {step}: {name} {x} vs {y}");
        }
        if step == 0 {
            // After one Adam step the first moment is (1 − β1)·g: the gradients themselves,
            // compared element by element (Adam's normalised steps would hide a wrong scale).
            assert_first_moments_close(&fast, &reference);
        }
    }
    let (sd_fast, sd_ref) = (fast.state_dict(), reference.state_dict());
    assert_eq!(sd_fast.len(), sd_ref.len());
    for ((name, x), (_, y)) in sd_fast.iter().zip(&sd_ref) {
        let d = (x - y).abs().max().double_value(&[]);
        let scale = y.abs().max().double_value(&[]).max(1e-3);
        assert!(d <= 2e-4 * scale, "{name}: differs by {d} (scale {scale})");
    }
    // The networks really moved, and the targets followed (τ = 0.005).
    let initial = agent(false).state_dict();
    let moved = |prefix: &str| {
        sd_fast.iter().zip(&initial).any(|((n, x), (_, y))| n.starts_with(prefix) && !x.equal(y))
    };
    assert!(
        moved("critic.qf") && moved("critic_target.qf") && moved("actor.latent_pi") && moved("actor.log_std")
    );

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
    for ((name, x), (_, y)) in fast.state_dict().iter().zip(&resumed.state_dict()) {
        // log α's own Adam moments are not in checkpoints (docs/checkpoint-format.md), so its
        // next step differs; this step still used the same α.
        if name != "log_ent_coef" {
            assert!(x.equal(y), "{name}: a resumed agent diverges");
        }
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
        if step == 0 {
            assert_first_moments_close(&fast, &reference);
        }
    }
    let sd = fast.state_dict();
    let get = |name: &str| &sd.iter().find(|(n, _)| n == name).unwrap().1;
    assert!(get("critic.qf0.2.weight").equal(get("critic.qf1.2.weight")), "the critics stayed tied");
    for ((name, x), (_, y)) in sd.iter().zip(&reference.state_dict()) {
        let d = (x - y).abs().max().double_value(&[]);
        assert!(d <= 2e-4 * y.abs().max().double_value(&[]).max(1e-3), "{name}: differs by {d}");
    }
}
