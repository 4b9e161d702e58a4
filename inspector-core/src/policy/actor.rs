//! The SAC actor (SB3 `Actor` with `MlpPolicy`): latent_pi = MLP(obs) with ReLU after every
//! layer, then two linear heads for the mean and the log std of u (before tanh), log std
//! clamped to [−20, 2].
//!
//! The two heads share their input, so they are kept as one fused `[2·A, H]` layer (one GEMM
//! instead of two); checkpoints store them split, under SB3's names `actor.mu.*` and
//! `actor.log_std.*`.
//!
//! With gSDE (`use_sde`), as SB3's actor: the mean head alone, clipped to [−2, 2]
//! (`clip_mean=2.0`, SB3's Hardtanh), and `actor.log_std` is the gSDE log std [H, A] over the
//! last hidden layer's features.

use super::cnn::{features, ImageEncoder, ImageEncoderSpec};
use super::dense_stack::DenseStack;
use super::gsde::NoiseMatrix;
use super::mlp::{Linear, Mlp};
use super::squashed_gaussian::SquashedGaussian;
use crate::checkpoint::TensorMap;
use crate::error::Result;
use tch::{nn, Tensor};

/// SB3's clamp of the actor's log std.
pub const LOG_STD_MIN: f64 = -20.0;
pub const LOG_STD_MAX: f64 = 2.0;
/// SB3's `clip_mean` of the gSDE actor.
pub const SDE_CLIP_MEAN: f64 = 2.0;

/// gSDE's parameters and current noise matrix.
#[derive(Debug)]
pub struct SacSde {
    pub log_std: Tensor,
    pub full_std: bool,
    pub noise: NoiseMatrix,
}

#[derive(Debug)]
pub struct SacActor {
    /// Image observations: SB3 CnnPolicy's `actor.features_extractor` before `latent_pi`.
    pub features: Option<ImageEncoder>,
    pub latent_pi: Mlp,
    /// Fused mean / log-std head: rows [0, A) are `mu`, rows [A, 2A) are `log_std`
    /// (the mean alone with gSDE).
    head: Linear,
    act_dim: i64,
    pub sde: Option<SacSde>,
}

impl SacActor {
    /// `sde`: Some((log_std_init, full_std)) for gSDE.
    pub fn new(
        path: &nn::Path,
        obs_dim: i64,
        act_dim: i64,
        net_arch: &[i64],
        sde: Option<(f64, bool)>,
        image: Option<&ImageEncoderSpec>,
    ) -> Self {
        let features = image.map(|spec| ImageEncoder::new(&(path / "features_extractor"), spec));
        let mlp_in = features.as_ref().map(|e| e.spec.features_dim as i64).unwrap_or(obs_dim);
        let latent_pi = Mlp::new(&(path / "latent_pi"), mlp_in, net_arch, true);
        let hidden = latent_pi.output_dim();
        let head = Linear::new(path, "head", hidden, if sde.is_some() { act_dim } else { 2 * act_dim });
        let sde = sde.map(|(init, full_std)| SacSde {
            log_std: path.var(
                "log_std",
                &[hidden, if full_std { act_dim } else { 1 }],
                nn::Init::Const(init),
            ),
            full_std,
            noise: NoiseMatrix::new(hidden, act_dim, path.device()),
        });
        Self { features, latent_pi, head, act_dim, sde }
    }

    /// latent_pi(features(obs)): the last hidden layer's activations.
    pub fn latent(&self, obs: &Tensor) -> Tensor {
        self.latent_pi.forward(&features(self.features.as_ref(), obs))
    }

    /// The action distribution for a batch of observations [B, obs_dim] (without gSDE).
    pub fn dist(&self, obs: &Tensor) -> SquashedGaussian {
        Self::dist_of_head(&self.head.forward(&self.latent(obs)), self.act_dim)
    }

    /// The distribution given the fused head's output [B, 2A]: mean, and log std clamped.
    pub fn dist_of_head(out: &Tensor, act_dim: i64) -> SquashedGaussian {
        let parts = out.split(act_dim, -1);
        let log_std = parts[1].clamp(LOG_STD_MIN, LOG_STD_MAX);
        SquashedGaussian::new(parts[0].shallow_clone(), log_std)
    }

    /// ∂L/∂(head output) from ∂L/∂mean and ∂L/∂log std, the backward of
    /// [`Self::dist_of_head`]: torch's clamp passes the gradient where the unclamped log std
    /// lies in [LOG_STD_MIN, LOG_STD_MAX].
    pub fn dist_of_head_backward(out: &Tensor, act_dim: i64, g_mean: &Tensor, g_log_std: &Tensor) -> Tensor {
        let raw = out.narrow(-1, act_dim, act_dim);
        let inside = raw.ge(LOG_STD_MIN).logical_and(&raw.le(LOG_STD_MAX));
        Tensor::cat(&[g_mean, &(g_log_std * inside)], -1)
    }

    /// latent_pi and the fused head as a [`DenseStack`] over the same parameters, for the
    /// hand-differentiated update; `None` with a CNN or gSDE, which that update does not cover.
    pub fn dense_stack(&self) -> Option<DenseStack> {
        if self.features.is_some() || self.sde.is_some() {
            return None;
        }
        Some(DenseStack::from_linear_params(&self.parameters()))
    }

    /// A sampled action in [-1, 1] with log π: reparameterised Gaussian noise, or gSDE's
    /// state-dependent noise of the current matrix.
    pub fn sample_with_log_prob(&self, obs: &Tensor) -> (Tensor, Tensor) {
        match &self.sde {
            None => self.dist(obs).rsample_with_log_prob(),
            Some(sde) => {
                let latent = self.latent(obs);
                let mean = self.head.forward(&latent).clamp(-SDE_CLIP_MEAN, SDE_CLIP_MEAN);
                let std = sde.log_std.exp();
                let std = if sde.full_std { std } else { std.expand([-1, self.act_dim], false) };
                sde.noise.sample_with_log_prob(&mean, &latent, &std)
            }
        }
    }

    /// The deterministic action tanh(mean).
    pub fn mode(&self, obs: &Tensor) -> Tensor {
        match &self.sde {
            None => self.dist(obs).mode(),
            Some(_) => self.head.forward(&self.latent(obs)).clamp(-SDE_CLIP_MEAN, SDE_CLIP_MEAN).tanh(),
        }
    }

    /// Every trainable tensor, in a fixed order (for the optimiser).
    pub fn parameters(&self) -> Vec<Tensor> {
        let mut v: Vec<Tensor> = self.features.as_ref().map(|e| e.parameters()).unwrap_or_default();
        v.extend(
            self.latent_pi.layers.iter().flat_map(|l| [l.weight.shallow_clone(), l.bias.shallow_clone()]),
        );
        v.push(self.head.weight.shallow_clone());
        v.push(self.head.bias.shallow_clone());
        if let Some(sde) = &self.sde {
            v.push(sde.log_std.shallow_clone());
        }
        v
    }

    /// Draws a new gSDE noise matrix (no-op without gSDE).
    pub fn reset_noise(&mut self) {
        if let Some(sde) = &mut self.sde {
            sde.noise.resample();
        }
    }

    /// Tensors under SB3's state_dict names (prefix `actor.`).
    pub fn state_dict(&self) -> Vec<(String, Tensor)> {
        let mut out = match &self.features {
            Some(cnn) => cnn.state_dict("actor.features_extractor"),
            None => Vec::new(),
        };
        for (k, l) in self.latent_pi.layers.iter().enumerate() {
            out.push((format!("actor.latent_pi.{}.weight", 2 * k), l.weight.detach()));
            out.push((format!("actor.latent_pi.{}.bias", 2 * k), l.bias.detach()));
        }
        let w = self.head.weight.detach().split(self.act_dim, 0);
        let b = self.head.bias.detach().split(self.act_dim, 0);
        out.push(("actor.mu.weight".into(), w[0].contiguous()));
        out.push(("actor.mu.bias".into(), b[0].contiguous()));
        match &self.sde {
            None => {
                out.push(("actor.log_std.weight".into(), w[1].contiguous()));
                out.push(("actor.log_std.bias".into(), b[1].contiguous()));
            }
            Some(sde) => out.push(("actor.log_std".into(), sde.log_std.detach().copy())),
        }
        out
    }

    /// Copies tensors saved by [`Self::state_dict`] into this actor.
    pub fn load_state_dict(&mut self, t: &TensorMap) -> Result<()> {
        tch::no_grad(|| -> Result<()> {
            if let Some(cnn) = &mut self.features {
                cnn.load_state_dict(t, "actor.features_extractor")?;
            }
            for (k, l) in self.latent_pi.layers.iter_mut().enumerate() {
                t.copy_into(&format!("actor.latent_pi.{}.weight", 2 * k), &mut l.weight)?;
                t.copy_into(&format!("actor.latent_pi.{}.bias", 2 * k), &mut l.bias)?;
            }
            if let Some(sde) = &mut self.sde {
                t.copy_into("actor.log_std", &mut sde.log_std)?;
                t.copy_into("actor.mu.weight", &mut self.head.weight)?;
                return t.copy_into("actor.mu.bias", &mut self.head.bias);
            }
            let w = Tensor::cat(&[t.get("actor.mu.weight")?, t.get("actor.log_std.weight")?], 0);
            let b = Tensor::cat(&[t.get("actor.mu.bias")?, t.get("actor.log_std.bias")?], 0);
            crate::checkpoint::copy_checked("actor.{mu,log_std}.weight", &w, &mut self.head.weight)?;
            crate::checkpoint::copy_checked("actor.{mu,log_std}.bias", &b, &mut self.head.bias)?;
            Ok(())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    /// The head's backward equals autograd's through split and clamp, with raw log stds below,
    /// inside and above [LOG_STD_MIN, LOG_STD_MAX] (no gradient outside).
    #[test]
    fn dist_of_head_backward_matches_autograd() {
        let out = Tensor::from_slice(&[0.3f32, -0.7, -25.0, 0.5, 1.1, 0.2, 1.5, 3.0])
            .view([2, 4])
            .set_requires_grad(true);
        let (g_mean, g_log_std) = (
            Tensor::ones([2, 2], (Kind::Float, Device::Cpu)),
            Tensor::full([2, 2], 2.0, (Kind::Float, Device::Cpu)),
        );
        let dist = SacActor::dist_of_head(&out, 2);
        let loss = (&dist.mean * &g_mean).sum(Kind::Float) + (&dist.log_std * &g_log_std).sum(Kind::Float);
        let reference = Tensor::run_backward(&[loss], &[&out], false, false);
        let got = SacActor::dist_of_head_backward(&out.detach(), 2, &g_mean, &g_log_std);
        assert!(got.equal(&reference[0]), "{got} vs {}", reference[0]);
        // Log std −25 (below) and 3.0 (above) pass no gradient; 0.5 and 1.5 do.
        assert_eq!(
            Vec::<f32>::try_from(got.flatten(0, -1)).unwrap(),
            vec![1.0, 1.0, 0.0, 2.0, 1.0, 1.0, 2.0, 0.0]
        );
    }
}
