//! The torch-free forward of inspector-explain (what the server and reports run) against the
//! tch models: on real trained checkpoints, on gSDE checkpoints of both algorithms whose means
//! exceed SB3's clip, and on a Shared-PW-Net (eq. 9): latents, prototype weights, means, the
//! std the agent samples with and actions to 1e-5; and the eq. 8–11 breakdown against a direct
//! computation.

use crate::common::{close, fixture_model, torch_rng, train_options};
use inspector_core::checkpoint;
use inspector_core::checkpoint::Algo;
use inspector_core::eval::{Policy, ProtoPolicy, SacPolicy};
use inspector_core::explain::model::Distribution;
use inspector_core::explain::{explain, Model};
use inspector_core::hyperparams::{ProtoHyperparams, SacHyperparams};
use inspector_core::train::{checkpoint_config, Agent, ProtoSacAgent, SacAgent, TrainOptions};
use std::path::Path;
use tch::{Device, Tensor};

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

#[test]
fn protosac_forward_matches_tch_to_1e5() {
    let _torch = torch_rng();
    let path = fixture_model("pendulum-protosac-seed0.safetensors");
    let tch_model = ProtoPolicy::load(&path, Device::Cpu).unwrap();
    let model = Model::load(&path).unwrap();
    let net = model.proto().unwrap();
    let n = 500;
    let obs = states(n);
    let x = Tensor::from_slice(&obs).view([n as i64, 3]);
    let out = tch_model.forward(&x, None);
    let z = Vec::<f32>::try_from(tch_model.encode(&x).flatten(0, -1)).unwrap();
    let w = Vec::<f32>::try_from(out.weights.flatten(0, -1)).unwrap();
    let mean = Vec::<f32>::try_from(out.mean.flatten(0, -1)).unwrap();
    let std = Vec::<f32>::try_from(out.std.unwrap().flatten(0, -1)).unwrap();
    let d = Vec::<f32>::try_from(out.distance.flatten(0, -1)).unwrap();
    let (h, p) = (net.latent_dim, net.n);
    for i in 0..n {
        let s = &obs[i * 3..(i + 1) * 3];
        let zi = net.latent(s);
        close(&zi, &z[i * h..(i + 1) * h], 1e-5, "latent");
        let sims = net.similarities(&zi);
        close(&sims.distance, &d[i * p..(i + 1) * p], 1e-5, "distance");
        let mix = net.output(&sims, None);
        close(&mix.weights, &w[i * p..(i + 1) * p], 1e-5, "weights");
        close(&mix.mean, &mean[i..i + 1], 1e-5, "mean");
        close(mix.std.as_ref().unwrap(), &std[i..i + 1], 1e-5, "std");
    }
    close(&model.deterministic_actions(&obs, n), &tch_model.deterministic_actions(&obs, n), 1e-5, "action");

    // Removing prototypes (the fidelity and pruning path) agrees as well.
    let mut keep = vec![true; p];
    for i in (0..p).step_by(3) {
        keep[i] = false;
    }
    let mask = Tensor::from_slice(&keep.iter().map(|&k| if k { 1f32 } else { 0.0 }).collect::<Vec<_>>());
    let masked = Vec::<f32>::try_from(tch_model.forward(&x, Some(&mask)).mean.flatten(0, -1)).unwrap();
    for i in 0..n {
        let sims = net.similarities(&net.latent(&obs[i * 3..(i + 1) * 3]));
        close(&net.output(&sims, Some(&keep)).mean, &masked[i..i + 1], 1e-5, "masked mean");
    }
}

#[test]
fn sac_forward_matches_tch_to_1e5() {
    let _torch = torch_rng();
    let path = fixture_model("pendulum-sac-seed0.safetensors");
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
    let _torch = torch_rng();
    let model = Model::load(&fixture_model("pendulum-protosac-seed0.safetensors")).unwrap();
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
            p.tau.unwrap() as f64 * sim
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
    let mu_wo: f64 =
        e.prototypes[1..].iter().map(|p| p.weight as f64 / rest * p.mu.as_ref().unwrap()[0] as f64).sum();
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

/// MountainCar observations over its box (position, velocity).
fn car_states(n: usize) -> Vec<f32> {
    (0..n)
        .flat_map(|i| {
            let x = -1.2 + 1.8 * ((i as f32 * 0.618).fract());
            let v = 0.07 * ((i as f32 * 1.37).sin());
            [x, v]
        })
        .collect()
}

fn options(algo: Algo, dir: &Path, hp: &SacHyperparams, proto: &ProtoHyperparams) -> TrainOptions {
    train_options("MountainCarContinuous-v0", algo, dir, hp, proto)
}

/// Saves `agent`, with the tensors named in `replace` replaced.
fn save(agent: &dyn Agent, opts: &TrainOptions, replace: &[(&str, Tensor)], path: &Path) {
    let env = inspector_core::envs::make_env(&opts.env_id).unwrap();
    let config = checkpoint_config(opts, agent, env.observation_space(), env.action_space(), 0, 0);
    assert!(config.hyperparams.use_sde, "MountainCar's default is gSDE");
    let tensors: Vec<(String, Tensor)> = agent
        .state_dict(None)
        .into_iter()
        .map(|(k, t)| match replace.iter().find(|(name, _)| *name == k) {
            Some((_, new)) => (k, new.shallow_clone()),
            None => (k, t),
        })
        .collect();
    checkpoint::save(path, &tensors, &config).unwrap();
}

/// gSDE's std sqrt(φ² · exp(log_std)² + 1e-6) in tch, from features φ [B, F] and log std [F, c].
fn gsde_std_tch(phi: &Tensor, log_std: &Tensor, act_dim: i64) -> Vec<f32> {
    let std = log_std.exp().expand([-1, act_dim], false);
    let var = phi.square().matmul(&std.square()) + 1e-6;
    Vec::<f32>::try_from(var.sqrt().flatten(0, -1)).unwrap()
}

#[test]
fn gsde_sac_is_explained_with_the_clipped_mean_it_acts_with() {
    let _torch = torch_rng();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sac-gsde.safetensors");
    tch::manual_seed(1);
    let hp = SacHyperparams {
        net_arch: vec![32, 32],
        ..SacHyperparams::for_env_algo("MountainCarContinuous-v0", Algo::Sac)
    };
    let agent = SacAgent::new(2, 1, &hp, None, Device::Cpu).unwrap();
    let opts = options(Algo::Sac, dir.path(), &hp, &ProtoHyperparams::default());
    // Rescale the mean layer so that its outputs W·h + b span [-4, 4] over the test states:
    // about half of them beyond SB3's clip at ±2.
    let n = 400;
    let obs = car_states(n);
    let x = Tensor::from_slice(&obs).view([n as i64, 2]);
    save(&agent, &opts, &[], &path);
    let (_, t) = checkpoint::load(&path).unwrap();
    let w = t.get("actor.mu.weight").unwrap().shallow_clone();
    let r = SacPolicy::load(&path, Device::Cpu).unwrap().latent(&x).matmul(&w.tr());
    let (lo, hi) = (r.min().double_value(&[]), r.max().double_value(&[]));
    let factor = 8.0 / (hi - lo);
    let bias = Tensor::from_slice(&[(-factor * (hi + lo) / 2.0) as f32]);
    save(&agent, &opts, &[("actor.mu.weight", &w * factor), ("actor.mu.bias", bias)], &path);

    let tch_model = SacPolicy::load(&path, Device::Cpu).unwrap();
    let model = Model::load(&path).unwrap();
    assert_eq!(model.distribution(), Distribution::Gsde);
    let n = 400;
    let obs = car_states(n);
    let x = Tensor::from_slice(&obs).view([n as i64, 2]);
    close(&model.deterministic_actions(&obs, n), &tch_model.deterministic_actions(&obs, n), 1e-5, "action");
    // The checkpoint's means do exceed the clip: without it the actions would differ.
    let (_, t) = checkpoint::load(&path).unwrap();
    let raw = Vec::<f32>::try_from(
        (tch_model.latent(&x).matmul(&t.get("actor.mu.weight").unwrap().tr())
            + t.get("actor.mu.bias").unwrap())
        .flatten(0, -1),
    )
    .unwrap();
    let beyond = raw.iter().filter(|m| m.abs() > 2.0 + 1e-3).count();
    assert!(beyond > n / 5 && beyond < n, "{beyond} of {n} means beyond ±2");
    // The std the agent samples with: gSDE's over the last hidden layer.
    let want = gsde_std_tch(&tch_model.latent(&x), t.get("actor.log_std").unwrap(), 1);
    for i in 0..n {
        let e = explain(&model, "m", &obs[2 * i..2 * i + 2], None).unwrap();
        assert!(e.mean[0].abs() <= 2.0, "the mean is clipped");
        close(
            &[(e.action[0])],
            &tch_model.deterministic_actions(&obs[2 * i..2 * i + 2], 1),
            1e-5,
            "explained action",
        );
        close(e.std.as_ref().unwrap(), &want[i..i + 1], 1e-5, "gSDE std");
    }
}

#[test]
fn gsde_protosac_is_explained_with_the_noise_it_samples() {
    let _torch = torch_rng();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("proto-gsde.safetensors");
    tch::manual_seed(2);
    let hp = SacHyperparams {
        net_arch: vec![32, 32],
        ..SacHyperparams::for_env_algo("MountainCarContinuous-v0", Algo::ProtoSac)
    };
    let proto = ProtoHyperparams {
        n_prototypes: 6,
        encoder_arch: vec![32],
        latent_dim: 8,
        action_latent_dim: 4,
        ..ProtoHyperparams::for_env("MountainCarContinuous-v0")
    };
    let mut agent = ProtoSacAgent::new(2, 1, &hp, &proto, None, Device::Cpu).unwrap();
    // Prototypes on encoded states, μ_i spread well past ±2 (a saturated, gSDE-trained policy).
    // (Source states away from the test states: next to a prototype, d → 0 and eq. 8's slope
    // 1/(d + ε) turns float noise in z into large similarity differences.)
    let sources = [-1.0f32, 0.005, -0.65, -0.02, -0.35, 0.03, -0.05, -0.04, 0.25, 0.015, 0.5, -0.01];
    let z = agent.encode(&Tensor::from_slice(&sources).view([6, 2]));
    tch::no_grad(|| {
        agent.actor.prototypes.copy_(&z);
        agent.actor.mu.copy_(&Tensor::from_slice(&[-3.5f32, -2.5, -1.0, 1.0, 2.5, 3.5]).view([6, 1]));
    });
    let opts = options(Algo::ProtoSac, dir.path(), &hp, &proto);
    save(&agent, &opts, &[], &path);

    let tch_model = ProtoPolicy::load(&path, Device::Cpu).unwrap();
    let model = Model::load(&path).unwrap();
    assert_eq!(model.distribution(), Distribution::Gsde);
    let net = model.proto().unwrap();
    let n = 400;
    let obs = car_states(n);
    let x = Tensor::from_slice(&obs).view([n as i64, 2]);
    let out = tch_model.forward(&x, None);
    let mean = Vec::<f32>::try_from(out.mean.flatten(0, -1)).unwrap();
    assert!(mean.iter().any(|m| m.abs() > 2.0), "μ_z exceeds ±2 and is not clipped");
    close(&model.deterministic_actions(&obs, n), &tch_model.deterministic_actions(&obs, n), 1e-5, "action");
    let (_, t) = checkpoint::load(&path).unwrap();
    let want = gsde_std_tch(&tch_model.encode(&x), t.get("actor.sde_log_std").unwrap(), 1);
    for i in 0..n {
        let e = explain(&model, "m", &obs[2 * i..2 * i + 2], None).unwrap();
        close(&e.mean, &mean[i..i + 1], 1e-5, "μ_z");
        close(e.std.as_ref().unwrap(), &want[i..i + 1], 1e-5, "gSDE std");
        // The σ_i are not what it samples from: the explanation does not show them.
        assert!(e.prototypes.iter().all(|p| p.sigma.is_none() && p.mu.is_some() && p.tau.is_some()));
        assert_eq!(e.distribution, Distribution::Gsde);
    }
    assert!(!net.sigma_is_sampled());
    assert!(inspector_core::explain::plots::gaussian_svg(net, 0, &model.info.action_space).is_none());
}
