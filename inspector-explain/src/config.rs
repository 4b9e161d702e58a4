//! The checkpoint schema: `__metadata__.config` of every checkpoint, typed, in one place
//! (docs/checkpoint-format.md is its normative description). The trainer writes it, and the
//! torch-free loader, the tch loader, the server and the reports read it through these types.

use crate::cnn::ImageEncoderSpec;
use crate::distill_config::DistillInfo;
use crate::evaluate::Evaluation;
use crate::hyperparams::{ProtoHyperparams, SacHyperparams};
use crate::model::Activation;
use inspector_envs::BoxSpace;
use serde::{Deserialize, Serialize};

/// The checkpoint format version this build writes and reads.
pub use crate::model_file::FORMAT_VERSION;

/// What trained a checkpoint, and so which networks its tensors hold.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Algo {
    /// Soft Actor-Critic with SB3's MLP policy (the anchor).
    Sac,
    /// ProtoSAC: the prototype actor of eq. 8, 10–11 trained with SAC.
    #[serde(rename = "protosac")]
    ProtoSac,
    /// Shared-PW-Net distilled from a SAC teacher, with the paper's linear head (eq. 9).
    SharedPwNet,
    /// A distilled student with ProtoSAC's mixture head instead (ours, not the paper's baseline).
    MixtureImitation,
}

impl Algo {
    pub const ALL: [Algo; 4] = [Algo::Sac, Algo::ProtoSac, Algo::SharedPwNet, Algo::MixtureImitation];

    /// The name in checkpoints and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            Algo::Sac => "sac",
            Algo::ProtoSac => "protosac",
            Algo::SharedPwNet => "shared_pw_net",
            Algo::MixtureImitation => "mixture_imitation",
        }
    }

    /// The actor decides by similarity to prototypes (every algorithm but SAC).
    pub fn has_prototypes(self) -> bool {
        self != Algo::Sac
    }

    /// Distilled from a teacher rather than trained by RL.
    pub fn is_distilled(self) -> bool {
        matches!(self, Algo::SharedPwNet | Algo::MixtureImitation)
    }
}

impl std::fmt::Display for Algo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Algo {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Algo::ALL.into_iter().find(|a| a.as_str() == s).ok_or_else(|| {
            let known: Vec<&str> = Algo::ALL.iter().map(|a| a.as_str()).collect();
            format!("unknown algo `{s}` (known: {})", known.join(", "))
        })
    }
}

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn algo_names_round_trip_in_json_and_on_the_command_line() {
        for a in Algo::ALL {
            let json = serde_json::to_string(&a).unwrap();
            assert_eq!(json, format!("\"{}\"", a.as_str()));
            assert_eq!(serde_json::from_str::<Algo>(&json).unwrap(), a);
            assert_eq!(a.as_str().parse::<Algo>().unwrap(), a);
        }
        assert!("ppo".parse::<Algo>().unwrap_err().contains("known: sac, protosac"));
    }
}
