//! ProtoSAC's own hyperparameters (paper Sections 4–5, Appendix B); everything else is SAC's.

use crate::error::{ExplainError, Result};
use serde::{Deserialize, Serialize};

/// ProtoSAC's own hyperparameters (paper Sections 4–5, Appendix B); everything else is SAC's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProtoHyperparams {
    /// N prototypes (paper: 30; 60 on InvertedPendulum).
    pub n_prototypes: i64,
    /// Hidden sizes of the state encoder f_s (ReLU after each); its last layer maps to
    /// `latent_dim` with no activation.
    pub encoder_arch: Vec<i64>,
    /// H, the dimension of z and of the prototypes. L_orth can only reach 0 when N ≤ H.
    pub latent_dim: i64,
    /// Width of the action encoder f_a (one linear layer, ReLU).
    pub action_latent_dim: i64,
    /// ε of eq. 8 (and of eq. 12).
    pub sim_eps: f64,
    /// τ of a newly chosen prototype is drawn uniformly from [low, high] ("randomly
    /// initialised"; the paper gives no range).
    #[serde(default = "default_tau_init")]
    pub tau_init: [f64; 2],
    /// Critic-only updates before actor updates start (paper: 3000).
    pub warmup_updates: u64,
    /// τ learns during the warm-up (paper, section 4 "Training": "In this phase, the
    /// importance weights τ are updated"); `false` freezes τ with the rest of the actor.
    /// Checkpoints written before the option existed froze it, hence the serde default.
    #[serde(default = "legacy_tau_in_warmup")]
    pub tau_in_warmup: bool,
    /// M: replace prototypes every M episodes (paper: 20; 0 disables).
    pub replace_every_episodes: u64,
    /// q: prototypes with τ below this quantile are replaced (paper: 0.5).
    pub replace_quantile: f64,
    /// γ of eq. 16 for L_orth and L_τ (paper: 1e-4).
    pub reg_gamma: f64,
    pub orth_loss: bool,
    pub ent_loss: bool,
    /// Every K updates project each prototype onto its nearest encoded replay state (0: never).
    pub project_every: u64,
    /// Replay states encoded when choosing, replacing or projecting prototypes and measuring drift.
    pub candidate_pool: usize,
}

impl Default for ProtoHyperparams {
    fn default() -> Self {
        Self {
            n_prototypes: 30,
            encoder_arch: vec![256],
            latent_dim: 32,
            action_latent_dim: 16,
            sim_eps: 1e-4,
            tau_init: default_tau_init(),
            warmup_updates: 3000,
            tau_in_warmup: true,
            replace_every_episodes: 20,
            replace_quantile: 0.5,
            reg_gamma: 1e-4,
            orth_loss: true,
            ent_loss: true,
            project_every: 0,
            candidate_pool: 4096,
        }
    }
}

impl ProtoHyperparams {
    pub fn for_env(env_id: &str) -> Self {
        let mut hp = Self::default();
        if env_id.starts_with("InvertedPendulum") {
            hp.n_prototypes = 60;
        }
        // Measured: with τ ~ U(0.5, 1.5) the weights P stayed nearly uniform on MountainCar
        // (latent distances 1.5–3 give similarities 0.3–0.5), every μ_i learned the same push
        // and the deterministic policy failed (−5.1 ± 1.1 after 50k steps) although the gSDE
        // exploration reached the goal; sharper initial τ let each prototype own a region.
        if env_id == "MountainCarContinuous-v0" {
            hp.tau_init = [5.0, 15.0];
        }
        // Replacement candidates go through the CNN: 512 frames (57 MB) rather than 4096.
        if env_id.strip_prefix("gym:").unwrap_or(env_id) == "CarRacing-v3" {
            hp.candidate_pool = 512;
        }
        hp
    }

    pub fn validate(&self) -> Result<()> {
        let fail = |m: &str| Err(ExplainError::Hyperparams(m.into()));
        if self.n_prototypes < 2 {
            return fail("n_prototypes must be at least 2");
        }
        if self.latent_dim < 1 || self.action_latent_dim < 1 {
            return fail("latent_dim and action_latent_dim must be >= 1");
        }
        if !(self.sim_eps > 0.0 && self.sim_eps < 1.0) {
            return fail("sim_eps must be in (0, 1)");
        }
        if !(0.0..=1.0).contains(&self.replace_quantile) {
            return fail("replace_quantile must be in [0, 1]");
        }
        if self.reg_gamma < 0.0 || !self.reg_gamma.is_finite() {
            return fail("reg_gamma must be >= 0");
        }
        if (self.candidate_pool as i64) < self.n_prototypes {
            return fail("candidate_pool must be at least n_prototypes");
        }
        let [lo, hi] = self.tau_init;
        if !(lo >= 0.0 && hi >= lo && hi.is_finite()) {
            return fail("tau_init must be [low, high] with 0 <= low <= high");
        }
        if self.encoder_arch.iter().any(|&h| h < 1) {
            return fail("encoder_arch must list positive layer sizes");
        }
        Ok(())
    }
}

fn default_tau_init() -> [f64; 2] {
    [0.5, 1.5]
}

/// Checkpoints written before `tau_in_warmup` existed froze τ in the warm-up.
fn legacy_tau_in_warmup() -> bool {
    false
}
