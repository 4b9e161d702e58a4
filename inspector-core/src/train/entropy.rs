//! SAC's entropy coefficient α (SB3 `ent_coef`): fixed, or learned by minimising
//! L_α = −mean(log α · (log π + H̄)) with Adam on log α, H̄ = −dim(A) unless given. Its state
//! in checkpoints: `log_ent_coef` and, when learned, `optimizer.ent_coef.*`
//! (docs/checkpoint-format.md).

use super::adam::ScalarAdam;
use crate::checkpoint::TensorMap;
use crate::error::Result;
use crate::hyperparams::{EntCoef, SacHyperparams};
use tch::Tensor;

#[derive(Clone, Debug)]
pub enum EntropyCoef {
    Learned { log_alpha: ScalarAdam, target: f64 },
    Fixed(f64),
}

impl EntropyCoef {
    pub fn new(hp: &SacHyperparams, act_dim: i64) -> Self {
        match hp.ent_coef {
            EntCoef::Auto { init } => EntropyCoef::Learned {
                // SB3: th.log(th.ones(1) * init), a float32 tensor.
                log_alpha: ScalarAdam::new((init as f32).ln(), hp.learning_rate),
                target: hp.target_entropy.unwrap_or(-(act_dim as f64)),
            },
            EntCoef::Fixed { value } => EntropyCoef::Fixed(value),
        }
    }

    /// α now (SB3: th.exp(log_ent_coef) in float32).
    pub fn value(&self) -> f64 {
        match self {
            EntropyCoef::Learned { log_alpha, .. } => f64::from(log_alpha.value.exp()),
            EntropyCoef::Fixed(v) => *v,
        }
    }

    /// One Adam step on log α given the batch mean of log π; returns L_α (0 when fixed).
    /// ∂L_α/∂log α = −(mean log π + H̄), so no autograd graph is needed.
    pub fn update(&mut self, mean_log_prob: f64) -> f64 {
        match self {
            EntropyCoef::Learned { log_alpha, target } => {
                let loss = -f64::from(log_alpha.value) * (mean_log_prob + *target);
                log_alpha.step(-(mean_log_prob + *target) as f32);
                loss
            }
            EntropyCoef::Fixed(_) => 0.0,
        }
    }

    /// `log_ent_coef` [1] (log α exactly as the agent holds it) and, when α is learned, its
    /// Adam state `optimizer.ent_coef.exp_avg`, `.exp_avg_sq`, `.step` [1] each.
    pub fn state_dict(&self) -> Vec<(String, Tensor)> {
        let one = |v: f32| Tensor::from_slice(&[v]);
        match self {
            EntropyCoef::Learned { log_alpha: a, .. } => vec![
                ("log_ent_coef".into(), one(a.value)),
                ("optimizer.ent_coef.exp_avg".into(), one(a.exp_avg)),
                ("optimizer.ent_coef.exp_avg_sq".into(), one(a.exp_avg_sq)),
                ("optimizer.ent_coef.step".into(), one(a.step as f32)),
            ],
            EntropyCoef::Fixed(v) => vec![("log_ent_coef".into(), one(v.ln() as f32))],
        }
    }

    /// Restores what [`Self::state_dict`] wrote (a fixed α keeps its configured value);
    /// checkpoints from before the Adam state was saved restore log α with fresh moments.
    pub fn load_state_dict(&mut self, t: &TensorMap) -> Result<()> {
        let scalar = |name: &str| -> Result<f32> { Ok(t.get(name)?.double_value(&[0]) as f32) };
        if let EntropyCoef::Learned { log_alpha, .. } = self {
            log_alpha.value = scalar("log_ent_coef")?;
            if t.tensors.contains_key("optimizer.ent_coef.exp_avg") {
                log_alpha.exp_avg = scalar("optimizer.ent_coef.exp_avg")?;
                log_alpha.exp_avg_sq = scalar("optimizer.ent_coef.exp_avg_sq")?;
                log_alpha.step = scalar("optimizer.ent_coef.step")? as u64;
            }
        }
        Ok(())
    }
}
