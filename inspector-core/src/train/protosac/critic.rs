//! ProtoSAC's critic side: the state encoder f_s, the action encoder f_a and the twin MLP on
//! [z, f_a(a)]. The online copy trains f_s (the only gradient f_s gets); the target copy is
//! its Polyak average and gives the Bellman target's latent.

use crate::checkpoint::TensorMap;
use crate::error::Result;
use crate::hyperparams::{ProtoHyperparams, SacHyperparams};
use crate::policy::cnn::ImageEncoderSpec;
use crate::policy::critic::TwinCritic;
use crate::policy::encoders::{ActionEncoder, StateEncoder};
use tch::nn;
use tch::Tensor;

/// The critic side: f_s, f_a and the twin MLP on [z, f_a(a)].
pub(super) struct ProtoCritic {
    pub encoder: StateEncoder,
    pub action_encoder: ActionEncoder,
    /// The twin MLP (the two-thread update takes views of its members).
    pub q: TwinCritic,
}

impl ProtoCritic {
    pub fn new(
        path: &nn::Path,
        obs_dim: i64,
        act_dim: i64,
        hp: &SacHyperparams,
        proto_hp: &ProtoHyperparams,
        image: Option<&ImageEncoderSpec>,
    ) -> Self {
        Self {
            encoder: StateEncoder::new(
                &(path / "encoder"),
                obs_dim,
                &proto_hp.encoder_arch,
                proto_hp.latent_dim,
                image,
            ),
            action_encoder: ActionEncoder::new(
                &(path / "action_encoder"),
                act_dim,
                proto_hp.action_latent_dim,
            ),
            q: TwinCritic::new(
                &(path / "q"),
                proto_hp.latent_dim + proto_hp.action_latent_dim,
                &hp.net_arch,
                2,
            ),
        }
    }

    /// Q-values [n, B, 1] for latents z and actions in [-1, 1].
    pub fn q_values(&self, z: &Tensor, actions: &Tensor) -> Tensor {
        self.q.forward(&Tensor::cat(&[z, &self.action_encoder.forward(actions)], 1))
    }

    /// Every trainable tensor in a fixed order: f_s (its CNN, then its layers), f_a, the twin MLP.
    pub fn parameters(&self) -> Vec<Tensor> {
        let mut v = self.encoder.parameters();
        v.push(self.action_encoder.layer.weight.shallow_clone());
        v.push(self.action_encoder.layer.bias.shallow_clone());
        v.extend(self.q.parameters().map(|t| t.shallow_clone()));
        v
    }

    pub fn state_dict(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut out = self.q.state_dict(prefix);
        out.extend(self.action_encoder.state_dict(&format!("{prefix}.action_encoder")));
        out
    }

    pub fn load_state_dict(&mut self, t: &TensorMap, prefix: &str) -> Result<()> {
        self.q.load_state_dict(t, prefix)?;
        self.action_encoder.load_state_dict(t, &format!("{prefix}.action_encoder"))
    }
}
