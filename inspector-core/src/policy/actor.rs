//! The SAC actor (SB3 `Actor` with `MlpPolicy`): latent_pi = MLP(obs) with ReLU after every
//! layer, then two linear heads for the mean and the log std of u (before tanh), log std
//! clamped to [−20, 2].
//!
//! The two heads share their input, so they are kept as one fused `[2·A, H]` layer (one GEMM
//! instead of two); checkpoints store them split, under SB3's names `actor.mu.*` and
//! `actor.log_std.*`.

use super::mlp::{Linear, Mlp};
use super::squashed_gaussian::SquashedGaussian;
use crate::checkpoint::TensorMap;
use crate::error::Result;
use tch::{nn, Tensor};

/// SB3's clamp of the actor's log std.
pub const LOG_STD_MIN: f64 = -20.0;
pub const LOG_STD_MAX: f64 = 2.0;

#[derive(Debug)]
pub struct SacActor {
    pub latent_pi: Mlp,
    /// Fused mean / log-std head: rows [0, A) are `mu`, rows [A, 2A) are `log_std`.
    head: Linear,
    act_dim: i64,
}

impl SacActor {
    pub fn new(path: &nn::Path, obs_dim: i64, act_dim: i64, net_arch: &[i64]) -> Self {
        let latent_pi = Mlp::new(&(path / "latent_pi"), obs_dim, net_arch, true);
        let hidden = latent_pi.output_dim();
        let head = Linear::new(path, "head", hidden, 2 * act_dim);
        Self { latent_pi, head, act_dim }
    }

    /// The action distribution for a batch of observations [B, obs_dim].
    pub fn dist(&self, obs: &Tensor) -> SquashedGaussian {
        let out = self.head.forward(&self.latent_pi.forward(obs));
        let parts = out.split(self.act_dim, -1);
        let log_std = parts[1].clamp(LOG_STD_MIN, LOG_STD_MAX);
        SquashedGaussian::new(parts[0].shallow_clone(), log_std)
    }

    /// Tensors under SB3's state_dict names (prefix `actor.`).
    pub fn state_dict(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        for (k, l) in self.latent_pi.layers.iter().enumerate() {
            out.push((format!("actor.latent_pi.{}.weight", 2 * k), l.weight.detach()));
            out.push((format!("actor.latent_pi.{}.bias", 2 * k), l.bias.detach()));
        }
        let w = self.head.weight.detach().split(self.act_dim, 0);
        let b = self.head.bias.detach().split(self.act_dim, 0);
        out.push(("actor.mu.weight".into(), w[0].contiguous()));
        out.push(("actor.mu.bias".into(), b[0].contiguous()));
        out.push(("actor.log_std.weight".into(), w[1].contiguous()));
        out.push(("actor.log_std.bias".into(), b[1].contiguous()));
        out
    }

    /// Copies tensors saved by [`Self::state_dict`] into this actor.
    pub fn load_state_dict(&mut self, t: &TensorMap) -> Result<()> {
        tch::no_grad(|| -> Result<()> {
            for (k, l) in self.latent_pi.layers.iter_mut().enumerate() {
                t.copy_into(&format!("actor.latent_pi.{}.weight", 2 * k), &mut l.weight)?;
                t.copy_into(&format!("actor.latent_pi.{}.bias", 2 * k), &mut l.bias)?;
            }
            let w = Tensor::cat(&[t.get("actor.mu.weight")?, t.get("actor.log_std.weight")?], 0);
            let b = Tensor::cat(&[t.get("actor.mu.bias")?, t.get("actor.log_std.bias")?], 0);
            crate::checkpoint::copy_checked("actor.{mu,log_std}.weight", &w, &mut self.head.weight)?;
            crate::checkpoint::copy_checked("actor.{mu,log_std}.bias", &b, &mut self.head.bias)?;
            Ok(())
        })
    }
}
