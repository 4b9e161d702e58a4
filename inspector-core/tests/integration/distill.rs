//! Shared-PW-Net distillation (`inspector_core::train::distill`, `protosac distill`): the losses
//! against hand computations, the Gumbel-softmax slot assignment, the projection step, and a
//! tiny distillation of the fixture SAC teacher read back by the torch-free explanation code.
//! (`protosac distill` itself is tested with the binary's tests, cli/tests/integration.)

use crate::common::{fixture_model, torch_rng, values};
use inspector_core::checkpoint;
use inspector_core::checkpoint::Algo;
use inspector_core::eval::{evaluate, load_policy};
use inspector_core::explain::model::Activation;
use inspector_core::explain::{self, fidelity, Model};
use inspector_core::train::distill::{
    anneal_temperature, cluster_loss, collect, distill, gumbel_noise, gumbel_softmax, imitation_loss,
    separation_loss, sigma_loss, slot_orthogonality_loss, DistillHyperparams, DistillOptions, SharedPwNet,
    Teacher,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;
use tch::{Device, Kind, Tensor};

fn teacher_path() -> PathBuf {
    fixture_model("pendulum-sac-seed0.safetensors")
}

fn t2(v: &[f32], rows: i64, cols: i64) -> Tensor {
    Tensor::from_slice(v).view([rows, cols])
}

fn close(a: f64, b: f64, tol: f64) {
    assert!((a - b).abs() < tol, "{a} vs {b}");
}

fn tiny() -> DistillHyperparams {
    DistillHyperparams {
        states: 400,
        n_prototypes: 4,
        pool_size: 8,
        latent_dim: 8,
        epochs: 4,
        head_epochs: 2,
        batch_size: 128,
        project_every: 2,
        ..DistillHyperparams::default()
    }
}

#[test]
fn losses_match_hand_computations() {
    let _torch = torch_rng();
    // Imitation: ((0.5 − 0.1)² + (−0.2 − 0.3)²) / 2.
    let l = imitation_loss(&t2(&[0.5, -0.2], 2, 1), &t2(&[0.1, 0.3], 2, 1));
    close(l.double_value(&[]), (0.16 + 0.25) / 2.0, 1e-7);

    // Cluster: the nearest prototype of each state, squared, averaged: (1² + 0.5²) / 2.
    let l = cluster_loss(&t2(&[1.0, 2.0, 3.0, 0.5], 2, 2));
    close(l.double_value(&[]), (1.0 + 0.25) / 2.0, 1e-7);

    // Separation, margin 1: p0 = (0, 0), p1 = (0.6, 0.8), p2 = (0, 0.5).
    // ‖p0 − p1‖ = 1 (no penalty), ‖p0 − p2‖ = 0.5, ‖p1 − p2‖ = √0.45.
    let p = t2(&[0.0, 0.0, 0.6, 0.8, 0.0, 0.5], 3, 2);
    let d12 = 0.45f64.sqrt();
    let all = (0.0 + 0.25 + (1.0 - d12).powi(2)) / 3.0;
    close(separation_loss(&p, &[0, 1, 2], 1.0).double_value(&[]), all, 1e-6);
    // Slots 0 and 2 on the same pool prototype: only the pairs with different prototypes count.
    close(separation_loss(&p, &[0, 1, 0], 1.0).double_value(&[]), (0.0 + (1.0 - d12).powi(2)) / 2.0, 1e-6);
    close(separation_loss(&p, &[3, 3, 3], 1.0).double_value(&[]), 0.0, 1e-12);
    // A larger margin penalises the unit-distance pair too.
    let wide = ((2.0f64 - 1.0).powi(2) + 1.5f64.powi(2) + (2.0 - d12).powi(2)) / 3.0;
    close(separation_loss(&p, &[0, 1, 2], 2.0).double_value(&[]), wide, 1e-6);

    // Slot orthogonality: q1 = (1/4, 3/4), q2 = (3/4, 1/4), ⟨q1, q2⟩ = 3/8 for both ordered pairs.
    let ln3 = 3f32.ln();
    let l = slot_orthogonality_loss(&t2(&[0.0, ln3, ln3, 0.0], 2, 2));
    close(l.double_value(&[]), 0.375, 1e-6);
    // Two slots sure of the same prototype: 1; sure of different ones: 0.
    close(slot_orthogonality_loss(&t2(&[30.0, 0.0, 30.0, 0.0], 2, 2)).double_value(&[]), 1.0, 1e-6);
    close(slot_orthogonality_loss(&t2(&[30.0, 0.0, 0.0, 30.0], 2, 2)).double_value(&[]), 0.0, 1e-6);

    // σ fit: σ_z = 0.5·1 + 0.5·3 = 2 against a teacher std of 1: (ln 2)²; P gets no gradient.
    let w = t2(&[0.5, 0.5], 1, 2).set_requires_grad(true);
    let sigma = t2(&[1.0, 3.0], 2, 1).set_requires_grad(true);
    let l = sigma_loss(&w, &sigma, &t2(&[1.0], 1, 1));
    close(l.double_value(&[]), 2f64.ln().powi(2), 1e-6);
    l.backward();
    assert!(!w.grad().defined() || values(&w.grad()).iter().all(|g| *g == 0.0));
    // d/dσ_k = 2 ln 2 · P_k / σ_z = ln 2 / 2 for both.
    for g in values(&sigma.grad()) {
        close(g as f64, 2f64.ln() / 2.0, 1e-6);
    }
}

#[test]
fn gumbel_slot_assignment() {
    let _torch = torch_rng();
    let logits =
        t2(&[0.3, -0.2, 0.1, 0.0, 1.0, 0.5, -1.0, 0.2, 0.0, 0.0, 0.4, -0.3], 3, 4).set_requires_grad(true);
    // Deterministic with a seed; another seed gives other noise.
    let g = gumbel_noise([3, 4], &mut ChaCha8Rng::seed_from_u64(7), Device::Cpu);
    let again = gumbel_noise([3, 4], &mut ChaCha8Rng::seed_from_u64(7), Device::Cpu);
    assert_eq!(values(&g), values(&again));
    assert_ne!(values(&g), values(&gumbel_noise([3, 4], &mut ChaCha8Rng::seed_from_u64(8), Device::Cpu)));

    // Hard: exactly one-hot in the forward pass, on argmax(logits / t + g) (ProtoPool's scaling).
    let q = gumbel_softmax(&logits, &g, 0.5, true);
    let qv = values(&q);
    let want = values(&(&logits.detach() / 0.5 + &g).argmax(-1, false).to_kind(Kind::Float));
    for r in 0..3 {
        let row = &qv[r * 4..(r + 1) * 4];
        assert!(row.iter().all(|v| *v == 0.0 || *v == 1.0), "{row:?}");
        assert_eq!(row.iter().sum::<f32>(), 1.0);
        assert_eq!(row[want[r] as usize], 1.0);
    }
    // The selected rows of a pool come out exactly (Q P picks prototypes, no blending).
    let pool = Tensor::randn([4, 5], (Kind::Float, Device::Cpu));
    let picked = q.detach().matmul(&pool);
    for (r, &j) in want.iter().enumerate() {
        assert_eq!(values(&picked.get(r as i64)), values(&pool.get(j as i64)));
    }

    // Gradients flow to the logits through the soft sample (straight-through).
    let w = Tensor::from_slice(&[1.0f32, -2.0, 0.5, 3.0]).view([1, 4]);
    (&q * &w).sum(Kind::Float).backward();
    let grad = values(&logits.grad());
    assert!(grad.iter().all(|v| v.is_finite()));
    assert!(grad.iter().any(|v| v.abs() > 1e-4), "{grad:?}");
    // ... and equal those of the soft Gumbel-softmax.
    let l2 = logits.detach().set_requires_grad(true);
    (&gumbel_softmax(&l2, &g, 0.5, false) * &w).sum(Kind::Float).backward();
    for (a, b) in grad.iter().zip(values(&l2.grad())) {
        close(*a as f64, b as f64, 1e-6);
    }

    // Annealing: geometric from the first to the last epoch, and a colder sample is sharper.
    close(anneal_temperature(0, 4, 1.0, 0.1), 1.0, 1e-12);
    close(anneal_temperature(1, 4, 1.0, 0.1), 0.1f64.powf(1.0 / 3.0), 1e-12);
    close(anneal_temperature(3, 4, 1.0, 0.1), 0.1, 1e-12);
    close(anneal_temperature(9, 4, 1.0, 0.1), 0.1, 1e-12);
    let ts: Vec<f64> = (0..10).map(|e| anneal_temperature(e, 10, 2.0, 0.05)).collect();
    assert!(ts.windows(2).all(|w| w[1] < w[0]), "{ts:?}");
    // A colder sample is sharper, and towards t → 0 it is the one-hot of argmax(logits): the
    // noise no longer decides. At t = 1 it does.
    let peak =
        |t: f64| gumbel_softmax(&logits.detach(), &g, t, false).max_dim(-1, false).0.min().double_value(&[]);
    assert!(peak(0.05) > peak(0.5), "{} {}", peak(0.05), peak(0.5));
    let best = values(&logits.detach().argmax(-1, false).to_kind(Kind::Float));
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut warm_choices = std::collections::BTreeSet::new();
    for _ in 0..100 {
        let noise = gumbel_noise([3, 4], &mut rng, Device::Cpu);
        let cold = values(&gumbel_softmax(&logits.detach(), &noise, 1e-3, true));
        for (r, &j) in best.iter().enumerate() {
            assert_eq!(cold[r * 4 + j as usize], 1.0);
        }
        let soft = values(&gumbel_softmax(&logits.detach(), &noise, 1e-3, false));
        assert!(soft.iter().zip(&cold).all(|(a, b)| (a - b).abs() < 1e-3), "{soft:?}");
        let warm = gumbel_softmax(&logits.detach(), &noise, 1.0, true).argmax(-1, false);
        warm_choices.insert(Vec::<i64>::try_from(&warm).unwrap());
    }
    assert!(warm_choices.len() > 5, "at t = 1 the noise explores: {warm_choices:?}");

    // Sampling follows the logits: a slot with a clear preference picks it almost always.
    let sure = t2(&[6.0, 0.0, 0.0], 1, 3);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let hits = (0..200)
        .filter(|_| {
            let q = gumbel_softmax(&sure, &gumbel_noise([1, 3], &mut rng, Device::Cpu), 1.0, true);
            q.double_value(&[0, 0]) == 1.0
        })
        .count();
    assert!(hits > 190, "{hits}/200");
}

#[test]
fn projection_puts_prototypes_on_distinct_training_latents() {
    let _torch = torch_rng();
    tch::manual_seed(0);
    let hp =
        DistillHyperparams { n_prototypes: 3, pool_size: 6, latent_dim: 4, ..DistillHyperparams::default() };
    let mut net = SharedPwNet::new(5, 1, &hp, Device::Cpu);
    let h = Tensor::randn([40, 5], (Kind::Float, Device::Cpu));
    let z = tch::no_grad(|| net.encode(&h));
    // Data rows 100, 101, …: the projection records rows, not positions.
    let rows: Vec<usize> = (100..140).collect();
    let before = values(&net.pool);
    let changes = net.project(&z, &rows);
    assert_eq!(changes.len(), 6);
    let mut used = Vec::new();
    for c in &changes {
        let b = c.row - 100;
        assert_eq!(values(&net.pool.get(c.pool_index as i64)), values(&z.get(b as i64)));
        assert_eq!(net.pool_sources[c.pool_index], Some(c.row));
        // `moved` is the distance from where the prototype was.
        let old = &before[c.pool_index * 4..(c.pool_index + 1) * 4];
        let dz: f64 = values(&z.get(b as i64)).iter().zip(old).map(|(a, o)| ((a - o) as f64).powi(2)).sum();
        close(c.moved as f64, dz.sqrt(), 1e-5);
        used.push(c.row);
    }
    used.sort_unstable();
    used.dedup();
    assert_eq!(used.len(), 6, "two prototypes on one state");
    // Right after projection, the slot prototypes are real states: drift 0.
    let protos = net.slot_prototypes(&net.assignment_matrix());
    let (_, drift) = net.nearest(&protos, &z);
    assert!(drift.iter().all(|d| *d < 1e-6), "{drift:?}");

    // A contested state goes to the nearest prototype; the other takes its own next nearest.
    let mut net = SharedPwNet::new(
        5,
        1,
        &DistillHyperparams { n_prototypes: 1, pool_size: 2, latent_dim: 2, ..hp },
        Device::Cpu,
    );
    // p0 = (0.25, 0), p1 = (0, 0); states s0 = (0.1, 0), s1 = (0.9, 0), s2 = (−0.5, 0): both
    // prototypes are nearest to s0, p1 more so; p0 then takes s1 (0.65 away; s2 is 0.75).
    tch::no_grad(|| net.pool.copy_(&t2(&[0.25, 0.0, 0.0, 0.0], 2, 2)));
    let latents = t2(&[0.1, 0.0, 0.9, 0.0, -0.5, 0.0], 3, 2);
    let c = net.project(&latents, &[0, 1, 2]);
    assert_eq!((c[0].row, c[1].row), (1, 0), "{c:?}");
}

#[test]
fn collection_is_labelled_by_the_teacher_and_deterministic() {
    let _torch = torch_rng();
    let teacher = Teacher::load(&teacher_path(), Device::Cpu).unwrap();
    let hp = DistillHyperparams { states: 300, ..DistillHyperparams::default() };
    let a = collect(&teacher, "Pendulum-v1", &hp, 1).unwrap();
    let b = collect(&teacher, "Pendulum-v1", &hp, 1).unwrap();
    assert_eq!(a.len(), 300);
    assert_eq!(a.obs, b.obs);
    assert_eq!(a.episodes, 2);
    // Labels are the teacher's deterministic actions on the visited states.
    let obs = Tensor::from_slice(&a.obs).view([300, 3]);
    let (act, std) = teacher.act(&obs);
    for (x, y) in values(&act).iter().zip(&a.actions) {
        close(*x as f64, *y as f64, 1e-6);
    }
    assert!(values(&std).iter().all(|s| *s > 0.0));
    assert_ne!(collect(&teacher, "Pendulum-v1", &hp, 2).unwrap().obs, a.obs);
}

#[test]
fn tiny_distillation_explains_like_protosac() {
    let _torch = torch_rng();
    let dir = tempfile::tempdir().unwrap();
    let hp = tiny();
    let opts = DistillOptions {
        teacher: teacher_path(),
        out_dir: dir.path().to_path_buf(),
        seed: 0,
        hyperparams: hp.clone(),
        device: Device::Cpu,
    };
    let mut seen = Vec::new();
    let summary = distill(&opts, &mut |s| seen.push((s.stage, s.projected, s.temperature))).unwrap();
    assert_eq!(seen.len(), hp.epochs + hp.head_epochs);
    assert_eq!(seen.iter().filter(|s| s.1).count(), 2, "projected after epochs 2 and 4");
    assert!(seen[0].2.unwrap() > seen[hp.epochs - 1].2.unwrap(), "the temperature anneals");
    assert!(dir.path().join("distill.json").exists());

    // The config: algo, encoder = teacher's latent_pi (ReLU) + projection (layernorm_tanh).
    let path = summary.checkpoint.clone();
    let config = checkpoint::read_config(&path).unwrap();
    let teacher = checkpoint::read_config(&teacher_path()).unwrap();
    assert_eq!(config.algo, Algo::SharedPwNet);
    assert_eq!(config.env_id, "Pendulum-v1");
    assert_eq!(config.hyperparams, teacher.hyperparams);
    assert_eq!(config.step, teacher.step + 400);
    let enc = config.architecture.encoder.clone().unwrap();
    let acts: Vec<Activation> = enc.iter().map(|l| l.activation).collect();
    assert_eq!(acts, [Activation::Relu, Activation::Relu, Activation::LayerNormTanh]);
    assert_eq!((enc[0].input, enc[1].output, enc[2].output), (3, 256, 8));
    let info = config.distill.clone().unwrap();
    assert_eq!(info.hyperparams, hp);
    assert_eq!((info.collected_states, info.train_states, info.val_states), (400, 360, 40));
    assert_eq!(info.slot_assignment.len(), 4);

    // The teacher's layers are copied in unchanged.
    let (_, t) = checkpoint::load(&path).unwrap();
    let (_, tt) = checkpoint::load(&teacher_path()).unwrap();
    for (ours, theirs) in
        [("encoder.0.weight", "actor.latent_pi.0.weight"), ("encoder.1.bias", "actor.latent_pi.2.bias")]
    {
        assert!(t.get(ours).unwrap().equal(tt.get(theirs).unwrap()), "{ours}");
    }
    // Exported prototypes are the pool rows the slots selected.
    let pool = t.get("distill.pool").unwrap();
    for (k, &j) in info.slot_assignment.iter().enumerate() {
        assert!(t.get("actor.prototypes").unwrap().get(k as i64).equal(&pool.get(j)));
    }

    // The torch-free model reads it as a prototype model; each prototype is the latent of its
    // recorded source state (drift 0 after the final projection).
    let model = Model::load(&path).unwrap();
    let net = model.proto().expect("a prototype model");
    assert_eq!(net.n, 4);
    let sources = net.source_states.as_ref().unwrap();
    for (i, d) in net.drift.as_ref().unwrap().iter().enumerate() {
        assert!(*d < 1e-3, "drift {d}");
        let z = net.latent(&sources[i * 3..(i + 1) * 3]);
        let err = z.iter().zip(net.prototype(i)).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
        assert!(err < 1e-4, "prototype {i} is {err} from its source state's latent");
    }
    // Eq. 9's prediction layer: W [A, K], no τ, μ, σ.
    assert_eq!(t.get("actor.prediction.weight").unwrap().size(), [1, 4]);
    assert!(t.get("actor.tau").is_err() && t.get("actor.mu").is_err() && t.get("actor.sigma").is_err());
    let w = values(t.get("actor.prediction.weight").unwrap());
    assert!(matches!(&net.head, explain::model::Head::Linear { weight } if *weight == w));
    assert_eq!(model.distribution(), explain::model::Distribution::Deterministic);

    // Explain a state the paper's way (eq. 9): contributions W_{·i} sim_i sum to the
    // prediction, the most active prototype is the most similar one, and the counterfactual
    // drops its term.
    let s = [1.0f32, 0.0, 0.5];
    let e = explain::explain(&model, "spw", &s, None).unwrap();
    assert_eq!(e.prototypes.len(), 4);
    assert_eq!(e.head, Some(explain::breakdown::HeadKind::Linear));
    assert!(e.std.is_none());
    let mut total = 0f64;
    for p in &e.prototypes {
        let col = p.prediction_weight.as_ref().unwrap();
        assert_eq!(col[0], w[p.index]);
        close(p.contribution[0] as f64, (col[0] * p.similarity) as f64, 1e-6);
        assert!(p.tau.is_none() && p.mu.is_none() && p.sigma.is_none());
        total += p.contribution[0] as f64;
    }
    close(total, e.mean[0] as f64, 1e-5);
    close(2.0 * (e.mean[0] as f64).tanh(), e.action[0] as f64, 1e-5);
    let most_similar = e.prototypes.iter().max_by(|a, b| a.similarity.total_cmp(&b.similarity)).unwrap();
    assert_eq!(e.most_active, Some(most_similar.index));
    let without = (total - most_similar.contribution[0] as f64).tanh();
    close(2.0 * without, e.action_without_most_active.as_ref().unwrap()[0] as f64, 1e-5);
    close(e.deviation.unwrap() as f64, (without - (e.mean[0] as f64).tanh()).powi(2), 1e-5);

    // The tch rebuild agrees with the torch-free one to 1e-5.
    let tch_proto = inspector_core::eval::ProtoPolicy::load(&path, Device::Cpu).unwrap();
    let obs: Vec<f32> = (0..200)
        .flat_map(|i| {
            let th = i as f32 * 0.7393;
            [th.cos(), th.sin(), (i as f32 * 1.37).sin() * 8.0]
        })
        .collect();
    let x = Tensor::from_slice(&obs).view([200, 3]);
    let out = tch_proto.forward(&x, None);
    assert!(out.std.is_none());
    let (tm, tw) = (values(&out.mean), values(&out.weights));
    for i in 0..200 {
        let sims = net.similarities(&net.latent(&obs[3 * i..3 * i + 3]));
        let o = net.output(&sims, None);
        close(o.mean[0] as f64, tm[i] as f64, 1e-5);
        for k in 0..4 {
            close(o.weights[k] as f64, tw[4 * i + k] as f64, 1e-5);
        }
    }
    let f = fidelity::fidelity(&model, 2, 0).unwrap();
    assert_eq!((f.n_prototypes, f.n_states), (4, 400));
    // The paper's metric again, from the tch model over the same visited states: the most
    // similar prototype's term dropped (eq. 9), the squared change of tanh, mean and std.
    let (_, states) = explain::evaluate::evaluate_collect(&model, "Pendulum-v1", 2, 0).unwrap();
    assert_eq!(states.len(), 400 * 3);
    let x = Tensor::from_slice(&states).view([400, 3]);
    let all = tch_proto.forward(&x, None);
    let top = values(&all.similarity.argmax(-1, false).to_kind(Kind::Float));
    let devs: Vec<f64> = (0..400)
        .map(|i| {
            let mut keep = [1f32; 4];
            keep[top[i] as usize] = 0.0;
            let without = tch_proto.forward(&x.narrow(0, i as i64, 1), Some(&Tensor::from_slice(&keep)));
            (all.mean.double_value(&[i as i64, 0]).tanh() - without.mean.double_value(&[0, 0]).tanh()).powi(2)
        })
        .collect();
    let (mean, std) = explain::evaluate::mean_std(&devs);
    close(f.fidelity.mean, mean, 1e-5);
    close(f.fidelity.std, std, 1e-5);
    assert!(mean > 0.0, "removing a prototype never changed the action");
    let tch_policy = load_policy(&path, Device::Cpu).unwrap();
    let (a, b) = (
        evaluate(tch_policy.as_ref(), "Pendulum-v1", 2, 0).unwrap(),
        evaluate(&model, "Pendulum-v1", 2, 0).unwrap(),
    );
    close(a.mean, b.mean, 1e-2);
}

#[test]
fn the_mixture_variant_is_exported_under_its_own_name() {
    let _torch = torch_rng();
    let dir = tempfile::tempdir().unwrap();
    let hp = DistillHyperparams {
        prediction_layer: inspector_core::train::distill::PredictionLayer::Mixture,
        ..tiny()
    };
    let opts = DistillOptions {
        teacher: teacher_path(),
        out_dir: dir.path().to_path_buf(),
        seed: 0,
        hyperparams: hp,
        device: Device::Cpu,
    };
    let summary = distill(&opts, &mut |_| {}).unwrap();
    assert_eq!(checkpoint::read_config(&summary.checkpoint).unwrap().algo, Algo::MixtureImitation);
    let model = Model::load(&summary.checkpoint).unwrap();
    let net = model.proto().unwrap();
    let explain::model::Head::Mixture { tau, sigma, .. } = &net.head else { panic!("a mixture head") };
    assert!(tau.iter().all(|t| *t >= 0.0) && sigma.iter().all(|s| *s > 0.0));
    assert!(summary.epochs.iter().all(|e| e.sigma.is_some()));
    let e = explain::explain(&model, "mix", &[1.0, 0.0, 0.5], None).unwrap();
    assert_eq!(e.head, Some(explain::breakdown::HeadKind::Mixture));
    assert!(e.prototypes.iter().all(|p| p.tau.is_some() && p.sigma.is_some()));
}
