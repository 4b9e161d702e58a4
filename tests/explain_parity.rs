//! The torch-free forward of inspector-explain (what the server and reports run) against the
//! tch models on real trained checkpoints: latents, prototype weights, μ_z, σ_z and actions to
//! 1e-5; and the eq. 8–11 breakdown against a direct computation.

use inspector_core::eval::{Policy, ProtoPolicy, SacPolicy};
use inspector_core::explain::{explain, Model};
use std::path::PathBuf;
use tch::{Device, Tensor};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/models").join(name)
}

/// Observations spread over Pendulum's observation box (cos θ, sin θ, θ̇) and a bit beyond.
fn states(n: usize) -> Vec<f32> {
    (0..n)
        .flat_map(|i| {
            let th = i as f32 * 0.7393;
            let thdot = ((i as f32 * 1.37).sin()) * 9.0;
            [th.cos(), th.sin(), thdot]
        })
        .collect()
}

fn close(a: &[f32], b: &[f32], tol: f32, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (k, (x, y)) in a.iter().zip(b).enumerate() {
        assert!((x - y).abs() <= tol, "{what}[{k}]: torch-free {x} vs tch {y}");
    }
}

#[test]
fn protosac_forward_matches_tch_to_1e5() {
    let path = fixture("pendulum-protosac-seed0.safetensors");
    let tch_model = ProtoPolicy::load(&path, Device::Cpu).unwrap();
    let model = Model::load(&path).unwrap();
    let net = model.proto().unwrap();
    let n = 500;
    let obs = states(n);
    let x = Tensor::from_slice(&obs).view([n as i64, 3]);
    let out = tch_model.mixture(&x, None);
    let z = Vec::<f32>::try_from(tch_model.encode(&x).flatten(0, -1)).unwrap();
    let w = Vec::<f32>::try_from(out.weights.flatten(0, -1)).unwrap();
    let mean = Vec::<f32>::try_from(out.mean.flatten(0, -1)).unwrap();
    let std = Vec::<f32>::try_from(out.std.flatten(0, -1)).unwrap();
    let d = Vec::<f32>::try_from(out.distance.flatten(0, -1)).unwrap();
    let (h, p) = (net.latent_dim, net.n);
    for i in 0..n {
        let s = &obs[i * 3..(i + 1) * 3];
        let zi = net.latent(s);
        close(&zi, &z[i * h..(i + 1) * h], 1e-5, "latent");
        let sims = net.similarities(&zi);
        close(&sims.distance, &d[i * p..(i + 1) * p], 1e-5, "distance");
        let mix = net.mixture(&sims.logits, None);
        close(&mix.weights, &w[i * p..(i + 1) * p], 1e-5, "weights");
        close(&mix.mean, &mean[i..i + 1], 1e-5, "mean");
        close(&mix.std, &std[i..i + 1], 1e-5, "std");
    }
    close(&model.deterministic_actions(&obs, n), &tch_model.deterministic_actions(&obs, n), 1e-5, "action");

    // Removing prototypes (the fidelity and pruning path) agrees as well.
    let mut keep = vec![true; p];
    for i in (0..p).step_by(3) {
        keep[i] = false;
    }
    let mask = Tensor::from_slice(&keep.iter().map(|&k| if k { 1f32 } else { 0.0 }).collect::<Vec<_>>());
    let masked = Vec::<f32>::try_from(tch_model.mixture(&x, Some(&mask)).mean.flatten(0, -1)).unwrap();
    for i in 0..n {
        let sims = net.similarities(&net.latent(&obs[i * 3..(i + 1) * 3]));
        close(&net.mixture(&sims.logits, Some(&keep)).mean, &masked[i..i + 1], 1e-5, "masked mean");
    }
}

#[test]
fn sac_forward_matches_tch_to_1e5() {
    let path = fixture("pendulum-sac-seed0.safetensors");
    let tch_model = SacPolicy::load(&path, Device::Cpu).unwrap();
    let model = Model::load(&path).unwrap();
    let obs = states(300);
    close(
        &model.deterministic_actions(&obs, 300),
        &tch_model.deterministic_actions(&obs, 300),
        1e-5,
        "action",
    );
}

#[test]
fn breakdown_follows_equations_8_to_11() {
    let model = Model::load(&fixture("pendulum-protosac-seed0.safetensors")).unwrap();
    let net = model.proto().unwrap();
    let s = [0.3f32, -0.95, 2.5];
    let e = explain(&model, "m", &s, None).unwrap();
    assert_eq!(e.prototypes.len(), net.n);
    // Sorted by weight, weights sum to 1, P_i ∝ exp(τ_i sim_i), sim from d (eq. 8).
    assert!(e.prototypes.windows(2).all(|w| w[0].weight >= w[1].weight));
    let total: f64 = e.prototypes.iter().map(|p| p.weight as f64).sum();
    assert!((total - 1.0).abs() < 1e-5);
    let eps = 1e-4f64;
    let logits: Vec<f64> = e
        .prototypes
        .iter()
        .map(|p| {
            let sim = ((p.distance as f64 + 1.0) / (p.distance as f64 + eps)).ln();
            assert!((sim - p.similarity as f64).abs() < 1e-5);
            p.tau as f64 * sim
        })
        .collect();
    let m = logits.iter().cloned().fold(f64::MIN, f64::max);
    let zsum: f64 = logits.iter().map(|l| (l - m).exp()).sum();
    for (p, l) in e.prototypes.iter().zip(&logits) {
        assert!(((l - m).exp() / zsum - p.weight as f64).abs() < 1e-5);
    }
    // μ_z = Σ P_i μ_i = Σ contributions (eq. 11); action = rescaled tanh(μ_z).
    let mu_z: f64 = e.prototypes.iter().map(|p| p.contribution[0] as f64).sum();
    assert!((mu_z - e.mean[0] as f64).abs() < 1e-5);
    assert!((2.0 * (e.mean[0] as f64).tanh() - e.action[0] as f64).abs() < 1e-5);
    // The counterfactual: drop the most active, renormalise the rest.
    let top = e.most_active.unwrap();
    assert_eq!(top, e.prototypes[0].index);
    let rest: f64 = e.prototypes[1..].iter().map(|p| p.weight as f64).sum();
    let mu_wo: f64 = e.prototypes[1..].iter().map(|p| p.weight as f64 / rest * p.mu[0] as f64).sum();
    let a_wo = mu_wo.tanh();
    assert!((2.0 * a_wo - e.action_without_most_active.as_ref().unwrap()[0] as f64).abs() < 1e-4);
    let dev = (a_wo - (e.mean[0] as f64).tanh()).powi(2);
    assert!((dev - e.deviation.unwrap() as f64).abs() < 1e-4);
    // `top` truncates the list, not the computation.
    let e3 = explain(&model, "m", &s, Some(3)).unwrap();
    assert_eq!(e3.prototypes.len(), 3);
    assert_eq!(e3.action, e.action);
    // Bad states are refused with a clear message.
    let err = explain(&model, "m", &[1.0, 0.0], None).unwrap_err().to_string();
    assert!(err.contains("state has 2 values") && err.contains("3"), "{err}");
    let err = explain(&model, "m", &[1.0, f32::NAN, 0.0], None).unwrap_err().to_string();
    assert!(err.contains("not a finite number"), "{err}");
}
