//! Loading a trained policy from a checkpoint and evaluating it deterministically.
//!
//! Evaluation runs E episodes as a batch: E env copies step in lockstep and the policy takes
//! one batched forward per env step. Episode i is reset with seed `seed + i`, so a result
//! depends only on the model, the env and the seed.

use crate::checkpoint::{self, CheckpointConfig};
use crate::envs::{make_env, Env};
use crate::error::{CoreError, Result};
use crate::policy::actor::SacActor;
use crate::policy::encoders::StateEncoder;
use crate::policy::proto_actor::{mixture, ProtoOutput};
use serde::{Deserialize, Serialize};
use std::path::Path;
use tch::{nn, Device, Tensor};

/// A policy that maps observations to deterministic actions in [-1, 1].
pub trait Policy {
    fn obs_dim(&self) -> usize;
    fn act_dim(&self) -> usize;
    /// Deterministic actions for `n` observations laid out row-major in `obs`.
    fn deterministic_actions(&self, obs: &[f32], n: usize) -> Vec<f32>;
}

/// A SAC actor loaded from a checkpoint.
pub struct SacPolicy {
    pub config: CheckpointConfig,
    _vs: nn::VarStore,
    actor: SacActor,
    device: Device,
}

impl SacPolicy {
    pub fn load(path: &Path, device: Device) -> Result<Self> {
        let (config, tensors) = checkpoint::load(path)?;
        checkpoint::expect_algo(path, &config, &["sac"])?;
        let vs = nn::VarStore::new(device);
        let mut actor = SacActor::new(
            &vs.root(),
            config.observation_space.dim() as i64,
            config.action_space.dim() as i64,
            &config.architecture.actor_net_arch,
            config
                .hyperparams
                .use_sde
                .then_some((config.hyperparams.log_std_init, config.hyperparams.full_std)),
        );
        actor.load_state_dict(&tensors).map_err(|e| match e {
            CoreError::Invalid(m) => CoreError::checkpoint(path, m),
            other => other,
        })?;
        Ok(Self { config, _vs: vs, actor, device })
    }
}

impl Policy for SacPolicy {
    fn obs_dim(&self) -> usize {
        self.config.observation_space.dim()
    }
    fn act_dim(&self) -> usize {
        self.config.action_space.dim()
    }
    fn deterministic_actions(&self, obs: &[f32], n: usize) -> Vec<f32> {
        let x = Tensor::from_slice(obs).view([n as i64, self.obs_dim() as i64]).to_device(self.device);
        let a = tch::no_grad(|| self.actor.mode(&x));
        Vec::<f32>::try_from(a.to_device(Device::Cpu).flatten(0, -1)).expect("f32 actions")
    }
}

/// A ProtoSAC policy rebuilt from a checkpoint's interpretable tensors only (`encoder.*`,
/// `actor.prototypes`, `actor.tau`, `actor.mu`, `actor.sigma`, `config.sim_eps`): exactly what
/// docs/checkpoint-format.md tells a NumPy user to compute.
pub struct ProtoPolicy {
    pub config: CheckpointConfig,
    _vs: nn::VarStore,
    encoder: StateEncoder,
    pub prototypes: Tensor,
    pub tau: Tensor,
    pub mu: Tensor,
    pub sigma: Tensor,
    pub sim_eps: f64,
    device: Device,
}

impl ProtoPolicy {
    pub fn load(path: &Path, device: Device) -> Result<Self> {
        let (config, t) = checkpoint::load(path)?;
        checkpoint::expect_algo(path, &config, &["protosac"])?;
        let bad = |m: &str| CoreError::checkpoint(path, m.to_string());
        let layers =
            config.architecture.encoder.clone().ok_or_else(|| bad("config has no architecture.encoder"))?;
        let sim_eps = config.sim_eps.ok_or_else(|| bad("config has no sim_eps"))?;
        let n_layers = layers.len();
        let valid = n_layers > 0
            && layers[..n_layers - 1].iter().all(|l| l.activation == "relu")
            && layers[n_layers - 1].activation == "layernorm_tanh";
        if !valid {
            return Err(bad("architecture.encoder must be relu layers followed by one layernorm_tanh layer"));
        }
        let hidden: Vec<i64> = layers[..layers.len() - 1].iter().map(|l| l.output).collect();
        let vs = nn::VarStore::new(device);
        let mut encoder = StateEncoder::new(
            &vs.root(),
            config.observation_space.dim() as i64,
            &hidden,
            layers[layers.len() - 1].output,
        );
        encoder.load_state_dict(&t, "encoder").map_err(|e| match e {
            CoreError::Invalid(m) => CoreError::checkpoint(path, m),
            other => other,
        })?;
        let get = |name: &str| t.get(name).map(|x| x.to_device(device));
        let (prototypes, tau, mu, sigma) =
            (get("actor.prototypes")?, get("actor.tau")?, get("actor.mu")?, get("actor.sigma")?);
        let (n, h) = (prototypes.size()[0], prototypes.size()[1]);
        let a = config.action_space.dim() as i64;
        if tau.size() != [n]
            || mu.size() != [n, a]
            || sigma.size() != [n, a]
            || h != layers[layers.len() - 1].output
        {
            return Err(bad("prototype tensors have inconsistent shapes"));
        }
        Ok(Self { config, _vs: vs, encoder, prototypes, tau, mu, sigma, sim_eps, device })
    }

    pub fn n_prototypes(&self) -> i64 {
        self.prototypes.size()[0]
    }

    /// z = f_s(s) for observations [B, obs_dim].
    pub fn encode(&self, obs: &Tensor) -> Tensor {
        tch::no_grad(|| self.encoder.forward(&obs.to_device(self.device)))
    }

    /// Eq. 8–11 for observations [B, obs_dim], optionally without some prototypes.
    pub fn mixture(&self, obs: &Tensor, keep: Option<&Tensor>) -> ProtoOutput {
        tch::no_grad(|| {
            let z = self.encode(obs);
            mixture(&z, &self.prototypes, &self.tau, &self.mu, &self.sigma, self.sim_eps, keep)
        })
    }
}

impl Policy for ProtoPolicy {
    fn obs_dim(&self) -> usize {
        self.config.observation_space.dim()
    }
    fn act_dim(&self) -> usize {
        self.config.action_space.dim()
    }
    fn deterministic_actions(&self, obs: &[f32], n: usize) -> Vec<f32> {
        let x = Tensor::from_slice(obs).view([n as i64, self.obs_dim() as i64]);
        let a = self.mixture(&x, None).mean.tanh();
        Vec::<f32>::try_from(a.to_device(Device::Cpu).flatten(0, -1)).expect("f32 actions")
    }
}

/// Returns of a deterministic evaluation.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct EvalResult {
    pub mean: f64,
    pub std: f64,
    pub returns: Vec<f64>,
    pub lengths: Vec<usize>,
}

impl EvalResult {
    pub fn from_returns(returns: Vec<f64>, lengths: Vec<usize>) -> Self {
        let (mean, std) = mean_std(&returns);
        Self { mean, std, returns, lengths }
    }
}

/// Mean and population standard deviation (NumPy's default, as SB3's `evaluate_policy`).
pub fn mean_std(xs: &[f64]) -> (f64, f64) {
    if xs.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

/// Runs `episodes` deterministic episodes of `policy` on `env_id` as one batch.
pub fn evaluate(policy: &dyn Policy, env_id: &str, episodes: usize, seed: u64) -> Result<EvalResult> {
    if episodes == 0 {
        return Err(CoreError::Invalid("episodes must be at least 1".into()));
    }
    let mut envs: Vec<Box<dyn Env>> = (0..episodes).map(|_| make_env(env_id)).collect::<Result<_, _>>()?;
    let (od, ad) = (policy.obs_dim(), policy.act_dim());
    if envs[0].observation_space().dim() != od || envs[0].action_space().dim() != ad {
        return Err(CoreError::Invalid(format!(
            "policy has obs/act dims {od}/{ad}, {env_id} has {}/{}",
            envs[0].observation_space().dim(),
            envs[0].action_space().dim()
        )));
    }
    let mut obs: Vec<Vec<f32>> =
        envs.iter_mut().enumerate().map(|(i, e)| e.reset(Some(seed + i as u64))).collect();
    let mut returns = vec![0.0; episodes];
    let mut lengths = vec![0usize; episodes];
    let mut running: Vec<usize> = (0..episodes).collect();
    while !running.is_empty() {
        let flat: Vec<f32> = running.iter().flat_map(|&i| obs[i].iter().copied()).collect();
        let actions = policy.deterministic_actions(&flat, running.len());
        let mut still = Vec::with_capacity(running.len());
        for (k, &i) in running.iter().enumerate() {
            let env = &mut envs[i];
            let a = env.action_space().unscale(&actions[k * ad..(k + 1) * ad]);
            let step = env.step(&a);
            returns[i] += step.reward;
            lengths[i] += 1;
            obs[i] = step.obs;
            if !(step.terminated || step.truncated) {
                still.push(i);
            }
        }
        running = still;
    }
    Ok(EvalResult::from_returns(returns, lengths))
}

/// Loads any supported checkpoint as a [`Policy`].
pub fn load_policy(path: &Path, device: Device) -> Result<Box<dyn Policy>> {
    let config = checkpoint::read_config(path)?;
    match config.algo.as_str() {
        "sac" => Ok(Box::new(SacPolicy::load(path, device)?)),
        "protosac" => Ok(Box::new(ProtoPolicy::load(path, device)?)),
        other => Err(CoreError::checkpoint(path, format!("unsupported algo `{other}`"))),
    }
}
