//! SAC's entropy coefficient α (SB3 `ent_coef`): fixed, or learned by minimising
//! L_α = −mean(log α · (log π + H̄)) with Adam on log α, H̄ = −dim(A) unless given.

use super::adam::ScalarAdam;
use crate::hyperparams::{EntCoef, SacHyperparams};

#[derive(Clone, Debug)]
pub enum EntropyCoef {
    Learned { log_alpha: ScalarAdam, target: f64 },
    Fixed(f64),
}

impl EntropyCoef {
    pub fn new(hp: &SacHyperparams, act_dim: i64) -> Self {
        match hp.ent_coef {
            EntCoef::Auto { init } => EntropyCoef::Learned {
                log_alpha: ScalarAdam::new(init.ln(), hp.learning_rate),
                target: hp.target_entropy.unwrap_or(-(act_dim as f64)),
            },
            EntCoef::Fixed { value } => EntropyCoef::Fixed(value),
        }
    }

    /// α now.
    pub fn value(&self) -> f64 {
        match self {
            EntropyCoef::Learned { log_alpha, .. } => log_alpha.value.exp(),
            EntropyCoef::Fixed(v) => *v,
        }
    }

    /// One Adam step on log α given the batch mean of log π; returns L_α (0 when fixed).
    /// ∂L_α/∂log α = −(mean log π + H̄), so no autograd graph is needed.
    pub fn update(&mut self, mean_log_prob: f64) -> f64 {
        match self {
            EntropyCoef::Learned { log_alpha, target } => {
                let loss = -log_alpha.value * (mean_log_prob + *target);
                log_alpha.step(-(mean_log_prob + *target));
                loss
            }
            EntropyCoef::Fixed(_) => 0.0,
        }
    }

    /// Restores log α from a checkpoint (a fixed α keeps its configured value).
    pub fn set_log_alpha(&mut self, v: f64) {
        if let EntropyCoef::Learned { log_alpha, .. } = self {
            log_alpha.value = v;
        }
    }
}
