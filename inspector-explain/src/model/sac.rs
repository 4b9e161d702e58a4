//! A SAC actor without libtorch: latent_pi, the mean head (clipped under gSDE as SB3's) and the
//! std the agent samples with.

use super::dense::{Dense, Mlp};
use super::proto::{Distribution, SdeLogStd};
use crate::cnn::{features, Cnn};

/// SB3's `clip_mean` of the gSDE actor: a Hardtanh(−2, 2) after the mean layer.
pub const SDE_CLIP_MEAN: f32 = 2.0;

/// A SAC actor: (for image observations, the CNN `actor.features_extractor`,) the latent_pi
/// MLP, then the mean and (without gSDE) log-std heads.
#[derive(Clone, Debug)]
pub struct SacNet {
    pub features: Option<Cnn>,
    pub latent_pi: Mlp,
    pub mu: Dense,
    /// `None` with gSDE, whose std depends on the noise matrix rather than the state alone.
    pub log_std: Option<Dense>,
    /// gSDE's log std [H, A] over the last hidden layer (`actor.log_std` of a gSDE model);
    /// with it the mean is clipped to ±[`SDE_CLIP_MEAN`] as SB3's actor does.
    pub sde_log_std: Option<SdeLogStd>,
}

/// The output of a SAC actor for one state.
#[derive(Clone, Debug)]
pub struct SacOutput {
    pub latent: Vec<f32>,
    /// Before tanh; clipped to ±2 under gSDE (SB3's `clip_mean`).
    pub mean: Vec<f32>,
    /// The std the agent samples with: exp(log_std head), or the gSDE std at this state.
    pub std: Vec<f32>,
}

impl SacNet {
    pub fn forward(&self, obs: &[f32]) -> SacOutput {
        let latent = self.latent_pi.forward(&features(self.features.as_ref(), obs));
        let mut mean = vec![0f32; self.mu.n_out];
        self.mu.forward(&latent, &mut mean);
        if self.sde_log_std.is_some() {
            mean.iter_mut().for_each(|m| *m = m.clamp(-SDE_CLIP_MEAN, SDE_CLIP_MEAN));
        }
        let std = match (&self.log_std, &self.sde_log_std) {
            (_, Some(sde)) => sde.std(&latent, self.mu.n_out),
            (Some(l), None) => {
                let mut ls = vec![0f32; l.n_out];
                l.forward(&latent, &mut ls);
                ls.iter().map(|v| v.clamp(-20.0, 2.0).exp()).collect()
            }
            (None, None) => unreachable!("a SAC actor has a log-std head or gSDE's log std"),
        };
        SacOutput { latent, mean, std }
    }

    pub fn distribution(&self) -> Distribution {
        if self.sde_log_std.is_some() {
            Distribution::Gsde
        } else {
            Distribution::Gaussian
        }
    }
}
