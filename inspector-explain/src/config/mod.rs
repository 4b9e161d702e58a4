//! The checkpoint schema: `__metadata__.config` of every checkpoint, typed, in one place
//! (docs/checkpoint-format.md is its normative description). The trainer writes it, and the
//! torch-free loader, the tch loader, the server and the reports read it through these types.
//! [`algo`]: which algorithm; [`distill`]: a distilled model's settings and origin;
//! [`image_encoder`]: the CNN of image observations; [`env_spaces`]: the envs a checkpoint may
//! name and their space sizes ([`CheckpointConfig::check`]).

pub mod algo;
pub mod distill;
pub mod env_spaces;
pub mod image_encoder;

pub use algo::Algo;

use crate::evaluate::Evaluation;
use crate::hyperparams::{ProtoHyperparams, SacHyperparams};
use distill::DistillInfo;
use image_encoder::ImageEncoderSpec;
use inspector_envs::BoxSpace;
use serde::{Deserialize, Serialize};

/// The checkpoint format version this build writes and reads.
pub use crate::model_file::FORMAT_VERSION;

/// The network shapes a checkpoint's tensors follow.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Architecture {
    /// Hidden sizes of the actor's MLP (`actor.latent_pi.*`), ReLU after each.
    pub actor_net_arch: Vec<i64>,
    /// Hidden sizes of each critic (`critic.qf{i}.*`), ReLU between layers.
    pub critic_net_arch: Vec<i64>,
    pub n_critics: i64,
    /// What follows each hidden layer of the actor and the critics (`relu`).
    pub activation: Activation,
    /// ProtoSAC: the state encoder f_s, layer by layer (`encoder.{k}.*`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub encoder: Option<Vec<LayerSpec>>,
    /// ProtoSAC: the action encoder f_a (`critic.action_encoder.*`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub action_encoder: Option<LayerSpec>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub n_prototypes: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub latent_dim: Option<i64>,
    /// Image observations: the CNN in front of the actor's MLP and each critic (SAC:
    /// `actor.features_extractor.*`, `critic.features_extractor.*`) or of f_s (ProtoSAC:
    /// `encoder.features_extractor.*`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image_encoder: Option<ImageEncoderSpec>,
}

/// What follows a linear layer; checkpoints name it in `architecture` (`relu`,
/// `layernorm_tanh`, `identity`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    #[serde(alias = "none")]
    Identity,
    Relu,
    #[serde(rename = "layernorm_tanh")]
    /// tanh((x − mean x) / sqrt(var x + 1e-5)) over the layer's outputs (f_s's last layer).
    LayerNormTanh,
}

/// One linear layer y = act(x Wᵀ + b) of an encoder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LayerSpec {
    pub input: i64,
    pub output: i64,
    /// `relu`, or `layernorm_tanh` after the last encoder layer (see docs/checkpoint-format.md).
    pub activation: Activation,
}

/// `__metadata__.config` of every checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CheckpointConfig {
    pub format_version: u32,
    pub algo: Algo,
    pub env_id: String,
    pub observation_space: BoxSpace,
    pub action_space: BoxSpace,
    pub architecture: Architecture,
    pub hyperparams: SacHyperparams,
    /// Env steps taken when this checkpoint was written.
    pub step: u64,
    /// Gradient updates done when this checkpoint was written.
    pub updates: u64,
    pub episodes: u64,
    pub seed: u64,
    /// The entropy coefficient α at this step (also stored as tensor `log_ent_coef`).
    pub ent_coef: f64,
    /// Which program wrote the file, e.g. `protosac 0.1.0`.
    pub created_by: String,
    /// ProtoSAC: ε of eq. 8.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sim_eps: Option<f64>,
    /// ProtoSAC: its own hyperparameters.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub protosac: Option<ProtoHyperparams>,
    /// Shared-PW-Net (`algo = "shared_pw_net"`): the teacher and the distillation settings
    /// (docs/shared-pw-net.md).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distill: Option<DistillInfo>,
    /// Observation normalisation the encoder expects; `none` (raw observations) for now.
    #[serde(default = "no_normalization")]
    pub observation_normalization: String,
    /// `best.safetensors`: the evaluation that made this the best model of its run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub evaluation: Option<Evaluation>,
    /// Wall seconds the training loop ran to reach `step`, evaluations during training left
    /// out and `--resume` runs summed (the paper's Table 5 compares these).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub train_seconds: Option<f64>,
    /// The CPU that training ran on, so that a training time always names its machine.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub train_cpu: Option<String>,
}

fn no_normalization() -> String {
    "none".into()
}

impl CheckpointConfig {
    /// What must hold for the config to describe a model that can be explained and run: a
    /// known env whose observation and action sizes these spaces have, bounds of one length per
    /// space (finite, low < high, for actions), and ε > 0 (eq. 8). The loaders (torch-free and,
    /// through `protosac eval`, the CLI's) refuse a checkpoint for the first problem found, in
    /// words.
    pub fn check(&self) -> Result<(), String> {
        for (what, space) in
            [("observation_space", &self.observation_space), ("action_space", &self.action_space)]
        {
            if space.low.len() != space.high.len() {
                return Err(format!(
                    "{what} has {} low bounds and {} high bounds",
                    space.low.len(),
                    space.high.len()
                ));
            }
            if let Some(i) = (0..space.low.len())
                .find(|&i| space.low[i].is_nan() || space.high[i].is_nan() || space.low[i] > space.high[i])
            {
                return Err(format!("{what} bound {i} is [{}, {}]", space.low[i], space.high[i]));
            }
        }
        let a = &self.action_space;
        if let Some(i) = (0..a.low.len())
            .find(|&i| !(a.low[i].is_finite() && a.high[i].is_finite() && a.low[i] < a.high[i]))
        {
            return Err(format!(
                "action_space bound {i} is [{}, {}]; actions need finite bounds with low < high",
                a.low[i], a.high[i]
            ));
        }
        let (od, ad) = (self.observation_space.dim(), self.action_space.dim());
        match env_spaces::dims(&self.env_id) {
            None => {
                return Err(format!("unknown env id `{}` (known: {})", self.env_id, env_spaces::known_ids()))
            }
            Some((o, act)) if (o, act) != (od, ad) => {
                return Err(format!(
                    "{} has {o} observation and {act} action values, the config's spaces have {od} and {ad}",
                    self.env_id
                ))
            }
            Some(_) => {}
        }
        if let Some(eps) = self.sim_eps {
            if !(eps.is_finite() && eps > 0.0) {
                return Err(format!("sim_eps is {eps}; ε of eq. 8 must be a finite number > 0"));
            }
        }
        Ok(())
    }
}
