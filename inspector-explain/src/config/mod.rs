//! The checkpoint schema: `__metadata__.config` of every checkpoint, typed, in one place
//! (docs/checkpoint-format.md is its normative description). The trainer writes it, and the
//! torch-free loader, the tch loader, the server and the reports read it through these types.
//! [`algo`]: which algorithm; [`distill`]: a distilled model's settings and origin;
//! [`image_encoder`]: the CNN of image observations.

pub mod algo;
pub mod distill;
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
