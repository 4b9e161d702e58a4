//! Our SAC and ProtoSAC gradient steps against an independent reference: scripts/reference_update.py,
//! one step in plain PyTorch (float64) written from the paper's equations and SB3's SAC.train().
//!
//! Each case gives both the same parameters θ₀ (our agent's checkpoint tensors), the same batch
//! and the same N(0, 1) draws, and compares every parameter's change θ − θ₀ relative to the
//! size of that change, so a target network that moves by τ·(θ − θ̄) is seen as clearly as a
//! critic that moves by a full step. Two things make the change informative:
//! - the targets start away from the critics (another seed's), so the Polyak step is large;
//! - every Adam moment starts as after many steps with exp_avg 0 and exp_avg_sq 0.1: from fresh
//!   moments Adam's first step is lr·sign(g), which hides the gradient's scale (a wrong γ or
//!   loss weight); from these it is nearly linear in g (for |g| up to about 10).
//!
//! The noise: our updates draw it from torch's generator, ξ for a ~ π(s) then ξ' for a' ~ π(s'),
//! both [B, A] (SB3's order); a case seeds the generator, draws the two, and seeds it again
//! before our update, so both sides use the same ξ, ξ'.

use crate::common::torch_rng;
use inspector_core::checkpoint::TensorMap;
use inspector_core::hyperparams::{EntCoef, ProtoHyperparams, SacHyperparams};
use inspector_core::train::{Agent, Batch, ProtoSacAgent, SacAgent, UpdateStats};
use rand::{Rng, SeedableRng};
use serde_json::{json, Value};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use tch::{Device, Kind, Tensor};

const OBS: i64 = 3;
const ACT: i64 = 2;
const B: i64 = 16;
/// The Adam state every parameter starts from (see the module doc); the step counts differ per
/// optimiser so that a mixed-up bias correction shows.
const ADAM_V0: f64 = 0.1;
const ADAM_STEPS: [(&str, i64); 3] = [("actor", 1000), ("critic", 1010), ("tau", 1020)];
/// |Δθ_ours − Δθ_ref| ≤ REL·max|Δθ_ref| + the float32 rounding of θ (per parameter tensor).
const REL: f64 = 2e-3;

type Named = HashMap<String, Tensor>;

/// One compared step: its inputs, what our update did, and the reference's settings.
struct Case {
    name: String,
    algo: &'static str,
    theta0: Named,
    ours: Named,
    stats: UpdateStats,
    hp: Value,
    proto: Value,
    batch: Named,
}

/// Copies: some state-dict tensors are views of the agent's live parameters.
fn named(v: Vec<(String, Tensor)>) -> Named {
    v.into_iter().map(|(k, t)| (k, t.copy())).collect()
}

/// A batch of B transitions with rewards in [−1, 0] and some terminal ones, plus the noise
/// torch's generator gives after `tch::manual_seed(noise_seed)`.
fn batch(seed: u64, noise_seed: i64) -> (Batch, Named) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut uniform =
        |n: i64, lo: f32, hi: f32| -> Vec<f32> { (0..n).map(|_| rng.gen_range(lo..hi)).collect() };
    let t = |v: Vec<f32>, w: i64| Tensor::from_slice(&v).view([B, w]);
    let b = Batch {
        obs: t(uniform(B * OBS, -1.0, 1.0), OBS),
        actions: t(uniform(B * ACT, -0.9, 0.9), ACT),
        next_obs: t(uniform(B * OBS, -1.0, 1.0), OBS),
        rewards: t(uniform(B, -1.0, 0.0), 1),
        dones: t((0..B).map(|k| if k % 5 == 0 { 1.0 } else { 0.0 }).collect(), 1),
    };
    tch::manual_seed(noise_seed);
    let opts = (Kind::Float, Device::Cpu);
    let (noise_pi, noise_next) = (Tensor::randn([B, ACT], opts), Tensor::randn([B, ACT], opts));
    let mut m = Named::new();
    for (k, v) in [
        ("obs", &b.obs),
        ("actions", &b.actions),
        ("next_obs", &b.next_obs),
        ("rewards", &b.rewards),
        ("dones", &b.dones),
        ("noise_pi", &noise_pi),
        ("noise_next", &noise_next),
    ] {
        m.insert(k.into(), v.copy());
    }
    (b, m)
}

/// θ₀: `state` with the targets of `other` (another seed's networks) and the Adam state of the
/// module doc (log α's excepted: fresh, as the reference's).
fn crafted(state: Named, other: &Named) -> Named {
    state
        .into_iter()
        .map(|(k, v)| {
            let group = k.strip_prefix("optimizer.").and_then(|r| r.split('.').next());
            let steps = |g: &str| ADAM_STEPS.iter().find(|(n, _)| *n == g).map(|s| s.1).expect("group");
            let v = if k.starts_with("critic_target.") {
                other[&k].copy()
            } else if k.starts_with("optimizer.ent_coef.") {
                // log α's Adam starts fresh, as the reference's own does.
                v
            } else if k.ends_with(".exp_avg") {
                v.zeros_like()
            } else if k.ends_with(".exp_avg_sq") {
                v.ones_like() * ADAM_V0
            } else if let (Some(g), true) = (group, k.ends_with(".step")) {
                Tensor::from_slice(&[steps(g) as f32])
            } else {
                v
            };
            (k, v)
        })
        .collect()
}

fn tensor_map(m: &Named) -> TensorMap {
    TensorMap { path: "crafted".into(), tensors: m.iter().map(|(k, v)| (k.clone(), v.copy())).collect() }
}

fn hp_json(hp: &SacHyperparams, n_updates: u64) -> Value {
    let ent = match hp.ent_coef {
        EntCoef::Auto { init } => json!({"mode": "auto", "init": init}),
        EntCoef::Fixed { value } => json!({"mode": "fixed", "value": value}),
    };
    json!({
        "learning_rate": hp.learning_rate, "gamma": hp.gamma, "tau": hp.tau,
        "target_update_interval": hp.target_update_interval, "n_updates": n_updates,
        "ent_coef": ent, "target_entropy": hp.target_entropy,
    })
}

fn sac_hp(ent_coef: EntCoef, interval: usize) -> SacHyperparams {
    SacHyperparams {
        net_arch: vec![32, 32],
        batch_size: B as usize,
        learning_rate: 0.03,
        // Not SB3's default 0.005, so a hard-coded τ shows too.
        tau: 0.02,
        gamma: 0.97,
        ent_coef,
        target_update_interval: interval,
        ..SacHyperparams::default()
    }
}

/// Our SAC step from the crafted θ₀ at update count `n`, with the two-thread update or autograd.
fn sac_case(name: &str, hp: &SacHyperparams, n: u64, parallel: bool) -> Case {
    tch::manual_seed(101);
    let other = named(SacAgent::new(OBS, ACT, hp, None, Device::Cpu).unwrap().state_dict());
    tch::manual_seed(1);
    let mut agent = SacAgent::new(OBS, ACT, hp, None, Device::Cpu).unwrap();
    let theta0 = crafted(named(agent.state_dict()), &other);
    agent.load_state_dict(&tensor_map(&theta0)).unwrap();
    agent.set_parallel_update(parallel);
    assert_eq!(agent.uses_parallel_update(), parallel);
    agent.n_updates = n;
    let (b, batch) = batch(7 + n, 500 + n as i64);
    tch::manual_seed(500 + n as i64);
    let stats = agent.update(&b);
    let ours = named(agent.state_dict());
    Case {
        name: name.into(),
        algo: "sac",
        theta0,
        ours,
        stats,
        hp: hp_json(hp, n),
        proto: Value::Null,
        batch,
    }
}

fn proto_hp(warmup: u64, tau_in_warmup: bool, orth: bool, ent: bool) -> ProtoHyperparams {
    ProtoHyperparams {
        n_prototypes: 5,
        encoder_arch: vec![16],
        latent_dim: 6,
        action_latent_dim: 4,
        warmup_updates: warmup,
        tau_in_warmup,
        // Far above the paper's 1e-4, so that L_τ and L_orth weigh in the gradients compared.
        reg_gamma: 0.3,
        orth_loss: orth,
        ent_loss: ent,
        ..ProtoHyperparams::default()
    }
}

/// Our ProtoSAC step from a crafted θ₀ at update count `n`: prototypes at encoded states,
/// distinct μ_i and σ_i (all-equal ones would give P no gradient), another seed's targets.
fn proto_case(name: &str, hp: &SacHyperparams, proto_hp: &ProtoHyperparams, n: u64) -> Case {
    tch::manual_seed(202);
    let other =
        named(ProtoSacAgent::new(OBS, ACT, hp, proto_hp, None, Device::Cpu).unwrap().state_dict(None));
    tch::manual_seed(2);
    let mut agent = ProtoSacAgent::new(OBS, ACT, hp, proto_hp, None, Device::Cpu).unwrap();
    let opts = (Kind::Float, Device::Cpu);
    let probe = Tensor::rand([proto_hp.n_prototypes, OBS], opts) * 2.0 - 1.0;
    let z = agent.encode(&probe);
    tch::no_grad(|| {
        agent.actor.prototypes.shallow_clone().copy_(&z);
        agent.actor.mu.shallow_clone().copy_(&(Tensor::randn([proto_hp.n_prototypes, ACT], opts) * 0.5));
        agent
            .actor
            .log_sigma
            .shallow_clone()
            .copy_(&(Tensor::randn([proto_hp.n_prototypes, ACT], opts) * 0.3 - 0.5));
    });
    let theta0 = crafted(named(agent.state_dict(None)), &other);
    agent.load_state_dict(&tensor_map(&theta0)).unwrap();
    agent.n_updates = n;
    let (b, batch) = batch(9 + n, 600 + n as i64);
    tch::manual_seed(600 + n as i64);
    let stats = agent.update(&b);
    let ours = named(agent.state_dict(None));
    let proto = json!({
        "warmup_updates": proto_hp.warmup_updates, "tau_in_warmup": proto_hp.tau_in_warmup,
        "reg_gamma": proto_hp.reg_gamma, "orth_loss": proto_hp.orth_loss, "ent_loss": proto_hp.ent_loss,
        "sim_eps": proto_hp.sim_eps,
    });
    Case { name: name.into(), algo: "protosac", theta0, ours, stats, hp: hp_json(hp, n), proto, batch }
}

fn write(m: &Named, path: &Path) {
    let v: Vec<(&str, &Tensor)> = m.iter().map(|(k, t)| (k.as_str(), t)).collect();
    Tensor::write_safetensors(&v, path).unwrap();
}

/// Runs the reference on every case (one interpreter for all); returns its tensors and losses.
fn reference(cases: &[Case]) -> Vec<(Named, Value)> {
    let dir = tempfile::tempdir().unwrap();
    let adam: serde_json::Map<String, Value> =
        ADAM_STEPS.iter().map(|(g, s)| (g.to_string(), json!({"exp_avg_sq": ADAM_V0, "step": s}))).collect();
    let mut manifest = Vec::new();
    let mut outs = Vec::new();
    for (k, c) in cases.iter().enumerate() {
        let p = |what: &str| dir.path().join(format!("{k}.{what}.safetensors"));
        write(&c.theta0, &p("state"));
        write(&c.batch, &p("batch"));
        outs.push(p("out"));
        manifest.push(json!({
            "algo": c.algo, "state": p("state"), "batch": p("batch"), "out": p("out"),
            "hp": c.hp, "proto": c.proto, "adam": adam,
        }));
    }
    let manifest_path = dir.path().join("manifest.json");
    std::fs::write(&manifest_path, json!({ "cases": manifest }).to_string()).unwrap();
    let python = inspector_core::envs::bridge::venv_dir().join("bin/python");
    assert!(python.exists(), "{} is missing: run `make setup-test`", python.display());
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scripts/reference_update.py");
    let mut cmd = Command::new(python);
    cmd.arg(script).arg(&manifest_path);
    inspector_core::envs::bridge::without_build_shim(&mut cmd);
    let out = cmd.output().unwrap();
    assert!(out.status.success(), "reference_update.py failed:\n{}", String::from_utf8_lossy(&out.stderr));
    outs.iter()
        .map(|p| {
            let t = named(Tensor::read_safetensors(p).unwrap());
            let stats =
                serde_json::from_str(&std::fs::read_to_string(p.with_extension("safetensors.json")).unwrap());
            (t, stats.unwrap())
        })
        .collect()
}

fn max_abs(t: &Tensor) -> f64 {
    if t.numel() == 0 {
        0.0
    } else {
        t.abs().max().double_value(&[])
    }
}

/// Every mismatch between our step and the reference's, one line each.
fn mismatches(c: &Case, reference: &Named, stats: &Value) -> Vec<String> {
    let mut bad = Vec::new();
    let d = |t: &Tensor| t.to_kind(Kind::Double);
    let mut names: Vec<&String> = reference.keys().collect();
    names.sort();
    for name in names {
        let r = &reference[name];
        if let Some(rest) = name.strip_prefix("optimizer.") {
            // Our moments are flat in our parameter order, the reference's in its own: compared
            // as sorted multisets (exp_avg_sq less β2·v0, the part the gradient adds).
            let o = d(&c.ours[name]);
            let (o, r) = if rest.ends_with(".exp_avg_sq") {
                (o - 0.999 * ADAM_V0, r - 0.999 * ADAM_V0)
            } else {
                (o, r.shallow_clone())
            };
            let (o, r) = (o.flatten(0, -1).sort(0, false).0, r.flatten(0, -1).sort(0, false).0);
            if o.size() != r.size() {
                bad.push(format!("{}: {name}: {} values vs {}", c.name, o.numel(), r.numel()));
                continue;
            }
            let err = max_abs(&(&o - &r));
            let scale = max_abs(&r);
            // Ours are float32: exp_avg_sq ≈ 0.999·v0 carries that rounding.
            if err > REL * scale + 2.0 * f64::from(f32::EPSILON) * ADAM_V0 {
                bad.push(format!("{}: {name}: differs by {err:.3e} (scale {scale:.3e})", c.name));
            }
            continue;
        }
        let Some(o) = c.ours.get(name) else {
            bad.push(format!("{}: {name}: not in our state", c.name));
            continue;
        };
        let t0 = d(&c.theta0[name]);
        let (dr, dours) = (r - &t0, d(o) - &t0);
        let scale = max_abs(&dr);
        let rounding = 2.0 * f64::from(f32::EPSILON) * max_abs(&t0).max(1.0);
        let err = max_abs(&(&dours - &dr));
        if scale == 0.0 {
            if max_abs(&dours) != 0.0 {
                bad.push(format!(
                    "{}: {name}: moved by {:.3e}, the reference kept it",
                    c.name,
                    max_abs(&dours)
                ));
            }
        } else if err > REL * scale + rounding {
            bad.push(format!(
                "{}: {name}: θ−θ₀ differs by {err:.3e} = {:.2}% of its size {scale:.3e}",
                c.name,
                100.0 * err / scale
            ));
        } else if scale < 20.0 * rounding {
            bad.push(format!("{}: {name}: change {scale:.3e} too small to compare", c.name));
        }
    }
    let s = &c.stats;
    let ours = [
        ("critic_loss", Some(s.critic_loss)),
        ("actor_loss", Some(s.actor_loss)),
        ("ent_coef", Some(s.ent_coef)),
        ("ent_coef_loss", Some(s.ent_coef_loss)),
        ("entropy", Some(s.entropy)),
        ("tau_loss", s.tau_loss),
        ("orth_loss", s.orth_loss),
        ("ent_loss", s.ent_loss),
    ];
    for (key, x) in ours {
        let want = stats.get(key).and_then(Value::as_f64);
        let same = match (x, want) {
            (Some(x), Some(y)) => (x - y).abs() <= 1e-4 * (1e-3 + y.abs()),
            (None, None) => true,
            _ => false,
        };
        if !same {
            bad.push(format!("{}: {key}: ours {x:?}, reference {want:?}", c.name));
        }
    }
    bad
}

fn check(cases: &[Case]) {
    let refs = reference(cases);
    let bad: Vec<String> = cases.iter().zip(&refs).flat_map(|(c, (t, s))| mismatches(c, t, s)).collect();
    assert!(bad.is_empty(), "{} mismatches with the PyTorch reference:\n{}", bad.len(), bad.join("\n"));
}

/// SAC, the two-thread update and the autograd one: a step without and one with the Polyak
/// update (interval 2), a learned α from 0.5 and a fixed α.
#[test]
fn sac_update_matches_the_pytorch_reference() {
    let _torch = torch_rng();
    let auto = sac_hp(EntCoef::Auto { init: 0.5 }, 2);
    let fixed = SacHyperparams { target_entropy: Some(-0.5), ..sac_hp(EntCoef::Fixed { value: 0.2 }, 1) };
    let mut cases = Vec::new();
    for parallel in [true, false] {
        let path = if parallel { "two-thread" } else { "autograd" };
        cases.push(sac_case(&format!("sac {path}, update 1 (no Polyak)"), &auto, 0, parallel));
        cases.push(sac_case(&format!("sac {path}, update 2 (Polyak)"), &auto, 1, parallel));
        cases.push(sac_case(&format!("sac {path}, fixed α"), &fixed, 5, parallel));
    }
    check(&cases);
}

/// ProtoSAC around the end of a 4-update warm-up (interval 2: the 4th update averages the
/// targets, the 5th does not), with τ learning in the warm-up or not, and each regulariser off.
#[test]
fn protosac_update_matches_the_pytorch_reference() {
    let _torch = torch_rng();
    let hp = sac_hp(EntCoef::Auto { init: 0.5 }, 2);
    let cases = vec![
        proto_case("protosac last warm-up update", &hp, &proto_hp(4, true, true, true), 3),
        proto_case("protosac warm-up, τ frozen", &hp, &proto_hp(4, false, true, true), 3),
        proto_case("protosac first actor update", &hp, &proto_hp(4, true, true, true), 4),
        proto_case("protosac --no-orth-loss", &hp, &proto_hp(4, true, false, true), 4),
        proto_case("protosac --no-ent-loss", &hp, &proto_hp(4, true, true, false), 4),
    ];
    check(&cases);
}
