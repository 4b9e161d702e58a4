//! Loading a trained policy from a checkpoint into tch, and evaluating it deterministically
//! (the batched episode loop is [`crate::explain::evaluate`], shared with the explanation math).

use crate::checkpoint::Algo;
use crate::checkpoint::{self, CheckpointConfig};
use crate::error::{CoreError, Result};
pub use crate::explain::evaluate::{evaluate, evaluate_collect, mean_std, EvalResult, Policy};
use crate::explain::model::Activation;
use crate::policy::actor::SacActor;
use crate::policy::encoders::StateEncoder;
use crate::policy::proto_actor::{linear_prediction, mixture};
use std::path::Path;
use tch::{nn, Device, Tensor};

/// A SAC actor loaded from a checkpoint.
pub struct SacPolicy {
    pub config: CheckpointConfig,
    pub(crate) _vs: nn::VarStore,
    pub(crate) actor: SacActor,
    pub(crate) device: Device,
}

impl SacPolicy {
    pub fn load(path: &Path, device: Device) -> Result<Self> {
        let (config, tensors) = checkpoint::load(path)?;
        checkpoint::expect_algo(path, &config, &[Algo::Sac])?;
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
            config.architecture.image_encoder.as_ref(),
        );
        actor.load_state_dict(&tensors).map_err(|e| match e {
            CoreError::Invalid(m) => CoreError::checkpoint(path, m),
            other => other,
        })?;
        Ok(Self { config, _vs: vs, actor, device })
    }

    /// The actor's last hidden layer for observations [B, obs_dim] (gSDE's features).
    pub fn latent(&self, obs: &Tensor) -> Tensor {
        tch::no_grad(|| self.actor.latent(&obs.to_device(self.device)))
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

/// The prediction layer of a [`ProtoPolicy`], as tensors.
pub enum TchHead {
    /// Eq. 10–11: τ [N], μ [N, A], σ [N, A].
    Mixture { tau: Tensor, mu: Tensor, sigma: Tensor },
    /// Eq. 9: W [A, N] (`actor.prediction.weight`, torch Linear layout, no bias).
    Linear { weight: Tensor },
}

/// What a [`ProtoPolicy`] computes for a batch.
pub struct ProtoPolicyOutput {
    /// [B, N]
    pub distance: Tensor,
    /// [B, N], eq. 8.
    pub similarity: Tensor,
    /// [B, N]: P (eq. 10), or sim / Σ sim over the kept prototypes (eq. 9's layer).
    pub weights: Tensor,
    /// [B, A]: μ_z (eq. 11) or W·sim (eq. 9), before tanh.
    pub mean: Tensor,
    /// [B, A]: σ_z (mixture); none for the linear layer.
    pub std: Option<Tensor>,
}

/// A prototype policy (ProtoSAC, Shared-PW-Net, a mixture imitation) rebuilt from a
/// checkpoint's interpretable tensors only (`encoder.*`, `actor.prototypes`, the prediction
/// layer's tensors, `config.sim_eps`): exactly what docs/checkpoint-format.md tells a NumPy
/// user to compute.
pub struct ProtoPolicy {
    pub config: CheckpointConfig,
    _vs: nn::VarStore,
    encoder: StateEncoder,
    pub prototypes: Tensor,
    pub head: TchHead,
    pub sim_eps: f64,
    device: Device,
}

impl ProtoPolicy {
    pub fn load(path: &Path, device: Device) -> Result<Self> {
        let (config, t) = checkpoint::load(path)?;
        checkpoint::expect_algo(path, &config, &[Algo::ProtoSac, Algo::SharedPwNet, Algo::MixtureImitation])?;
        let bad = |m: &str| CoreError::checkpoint(path, m.to_string());
        let layers =
            config.architecture.encoder.clone().ok_or_else(|| bad("config has no architecture.encoder"))?;
        let sim_eps = config.sim_eps.ok_or_else(|| bad("config has no sim_eps"))?;
        let n_layers = layers.len();
        let valid = n_layers > 0
            && layers[..n_layers - 1].iter().all(|l| l.activation == Activation::Relu)
            && layers[n_layers - 1].activation == Activation::LayerNormTanh;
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
            config.architecture.image_encoder.as_ref(),
        );
        encoder.load_state_dict(&t, "encoder").map_err(|e| match e {
            CoreError::Invalid(m) => CoreError::checkpoint(path, m),
            other => other,
        })?;
        let get = |name: &str| t.get(name).map(|x| x.to_device(device));
        let prototypes = get("actor.prototypes")?;
        let (n, h) = (prototypes.size()[0], prototypes.size()[1]);
        let a = config.action_space.dim() as i64;
        let head = if config.algo == Algo::SharedPwNet {
            if !t.tensors.contains_key("actor.prediction.weight") && t.tensors.contains_key("actor.tau") {
                return Err(bad(crate::explain::model::LEGACY_SHARED_PW_NET));
            }
            let weight = get("actor.prediction.weight")?;
            if weight.size() != [a, n] {
                return Err(bad("actor.prediction.weight must be [A, N]"));
            }
            TchHead::Linear { weight }
        } else {
            let (tau, mu, sigma) = (get("actor.tau")?, get("actor.mu")?, get("actor.sigma")?);
            if tau.size() != [n] || mu.size() != [n, a] || sigma.size() != [n, a] {
                return Err(bad("prototype tensors have inconsistent shapes"));
            }
            TchHead::Mixture { tau, mu, sigma }
        };
        if h != layers[layers.len() - 1].output {
            return Err(bad("actor.prototypes and the encoder's latent differ in size"));
        }
        Ok(Self { config, _vs: vs, encoder, prototypes, head, sim_eps, device })
    }

    pub fn n_prototypes(&self) -> i64 {
        self.prototypes.size()[0]
    }

    /// z = f_s(s) for observations [B, obs_dim].
    pub fn encode(&self, obs: &Tensor) -> Tensor {
        tch::no_grad(|| self.encoder.forward(&obs.to_device(self.device)))
    }

    /// Eq. 8 and the prediction layer for observations [B, obs_dim], optionally without some
    /// prototypes (`keep` [N], 1 keep, 0 remove).
    pub fn forward(&self, obs: &Tensor, keep: Option<&Tensor>) -> ProtoPolicyOutput {
        tch::no_grad(|| {
            let z = self.encode(obs);
            match &self.head {
                TchHead::Mixture { tau, mu, sigma } => {
                    let o = mixture(&z, &self.prototypes, tau, mu, sigma, self.sim_eps, keep);
                    ProtoPolicyOutput {
                        distance: o.distance,
                        similarity: o.similarity,
                        weights: o.weights,
                        mean: o.mean,
                        std: Some(o.std),
                    }
                }
                TchHead::Linear { weight } => {
                    let (distance, similarity, weights, mean) =
                        linear_prediction(&z, &self.prototypes, weight, self.sim_eps, keep);
                    ProtoPolicyOutput { distance, similarity, weights, mean, std: None }
                }
            }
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
        let a = self.forward(&x, None).mean.tanh();
        Vec::<f32>::try_from(a.to_device(Device::Cpu).flatten(0, -1)).expect("f32 actions")
    }
}

/// Loads any supported checkpoint as a [`Policy`].
pub fn load_policy(path: &Path, device: Device) -> Result<Box<dyn Policy>> {
    let config = checkpoint::read_config(path)?;
    if config.algo.has_prototypes() {
        Ok(Box::new(ProtoPolicy::load(path, device)?))
    } else {
        Ok(Box::new(SacPolicy::load(path, device)?))
    }
}
