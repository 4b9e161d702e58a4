//! The distillation schema of a `shared_pw_net` / `mixture_imitation` checkpoint's
//! `config.distill` (docs/shared-pw-net.md): the settings, the prediction layer and where the
//! model came from. Torch-free, beside the rest of what a reader of the file needs; the
//! training itself is inspector-core's `train::distill`.

use super::Algo;
use crate::error::ExplainError;
use crate::hyperparams::overrides::{field_names, parse_override, set_field};
use serde::{Deserialize, Serialize};

type Result<T> = std::result::Result<T, ExplainError>;

fn hp_error(message: impl Into<String>) -> ExplainError {
    ExplainError::Hyperparams(message.into())
}

/// Distillation settings, stored in the checkpoint's `config.distill.hyperparams`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DistillHyperparams {
    /// States collected with the teacher (split into training and validation rows).
    pub states: usize,
    /// Odd-numbered collection episodes add N(0, explore_noise²) to the teacher's action in
    /// normalised units [-1, 1] (then clip); even ones follow the teacher exactly. The labels
    /// are always the teacher's deterministic action on the visited state.
    pub explore_noise: f64,
    /// In the noisy episodes, the probability of a uniform random action instead.
    pub random_action_prob: f64,
    /// Fraction of the states held out to measure imitation on unseen states.
    pub val_fraction: f64,
    /// K: slots, i.e. prototypes of the exported model.
    pub n_prototypes: i64,
    /// M: prototypes in the pool the slots choose from (M ≥ K).
    pub pool_size: i64,
    /// H: dimension of the learned projection z and of the prototypes.
    pub latent_dim: i64,
    /// Hidden sizes of the learned projection after the teacher's latent (ReLU after each);
    /// its last layer maps to `latent_dim` with `layernorm_tanh`.
    pub projection_arch: Vec<i64>,
    /// ε of eq. 8.
    pub sim_eps: f64,
    /// Epochs of joint training (encoder projection, pool, slot logits, head).
    pub epochs: usize,
    /// Epochs of the last-layer stage after the final projection (τ, μ, σ only).
    pub head_epochs: usize,
    pub batch_size: usize,
    /// Adam learning rate of the representation (projection and pool).
    pub learning_rate: f64,
    /// Adam learning rate of the prediction layer (τ, μ, σ) and of the slot logits.
    pub head_learning_rate: f64,
    /// Gumbel-softmax temperature of the first and the last joint epoch (geometric in between).
    pub gumbel_temperature: [f64; 2],
    /// Project the pool onto training latents every this many joint epochs (0: only at the end).
    pub project_every: usize,
    /// Weight of the cluster loss (ProtoPNet λ₁).
    pub cluster_weight: f64,
    /// Weight and margin of the separation loss.
    pub separation_weight: f64,
    pub separation_margin: f64,
    /// Weight of ProtoPool's slot orthogonality loss.
    pub orthogonality_weight: f64,
    /// Weight of the σ fit (log σ_z against the teacher's log std).
    pub sigma_weight: f64,
    /// Initial τ of every slot (mixture).
    pub tau_init: f64,
    /// The prediction layer: `linear` (eq. 9, Shared-PW-Net) or `mixture` (eq. 10–11).
    /// Checkpoints written before the choice existed were mixtures.
    #[serde(default = "legacy_prediction_layer")]
    pub prediction_layer: PredictionLayer,
    /// Std of the initial W of the linear layer.
    #[serde(default = "default_prediction_init_std")]
    pub prediction_init_std: f64,
}

/// The layer that maps the K similarities to the actions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PredictionLayer {
    /// Eq. 9: a_j = tanh(Σ_k W_jk sim_k), the paper's Shared-PW-Net (`algo = "shared_pw_net"`).
    Linear,
    /// Eq. 10–11 by imitation (`algo = "mixture_imitation"`), ours.
    Mixture,
}

impl PredictionLayer {
    /// The checkpoint's `algo` for this layer.
    pub fn algo(self) -> Algo {
        match self {
            PredictionLayer::Linear => Algo::SharedPwNet,
            PredictionLayer::Mixture => Algo::MixtureImitation,
        }
    }
}

fn legacy_prediction_layer() -> PredictionLayer {
    PredictionLayer::Mixture
}

fn default_prediction_init_std() -> f64 {
    0.1
}

impl Default for DistillHyperparams {
    fn default() -> Self {
        Self {
            states: 10_000,
            explore_noise: 0.3,
            random_action_prob: 0.05,
            val_fraction: 0.1,
            n_prototypes: 10,
            pool_size: 20,
            latent_dim: 16,
            projection_arch: vec![],
            sim_eps: 1e-4,
            epochs: 60,
            head_epochs: 20,
            batch_size: 256,
            learning_rate: 1e-3,
            head_learning_rate: 3e-2,
            gumbel_temperature: [1.0, 0.1],
            project_every: 20,
            cluster_weight: 0.05,
            separation_weight: 0.05,
            separation_margin: 1.0,
            orthogonality_weight: 1.0,
            sigma_weight: 0.1,
            tau_init: 3.0,
            prediction_layer: PredictionLayer::Linear,
            prediction_init_std: default_prediction_init_std(),
        }
    }
}

impl DistillHyperparams {
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(hp_error(m));
        if self.n_prototypes < 1 || self.pool_size < self.n_prototypes {
            return bad(format!(
                "need 1 ≤ n_prototypes ≤ pool_size, got {} and {}",
                self.n_prototypes, self.pool_size
            ));
        }
        if self.latent_dim < 1 || self.projection_arch.iter().any(|&h| h < 1) {
            return bad("latent_dim and projection_arch sizes must be at least 1".into());
        }
        if !(0.0..1.0).contains(&self.val_fraction) {
            return bad(format!("val_fraction must be in [0, 1), got {}", self.val_fraction));
        }
        let train = self.states - (self.states as f64 * self.val_fraction) as usize;
        if train < self.pool_size as usize {
            return bad(format!(
                "{} training states cannot hold {} distinct prototypes",
                train, self.pool_size
            ));
        }
        if self.batch_size == 0 || self.epochs == 0 {
            return bad("batch_size and epochs must be at least 1".into());
        }
        let [t0, t1] = self.gumbel_temperature;
        if !(t0 > 0.0 && t1 > 0.0 && t0.is_finite() && t1.is_finite()) {
            return bad("gumbel_temperature must be two positive numbers".into());
        }
        if !(self.sim_eps > 0.0 && self.sim_eps < 1.0) {
            return bad(format!("sim_eps must be in (0, 1), got {}", self.sim_eps));
        }
        let weights = [
            self.explore_noise,
            self.cluster_weight,
            self.separation_weight,
            self.separation_margin,
            self.orthogonality_weight,
            self.sigma_weight,
            self.learning_rate,
            self.head_learning_rate,
            self.tau_init,
            self.prediction_init_std,
        ];
        if weights.iter().any(|w| !w.is_finite() || *w < 0.0)
            || !(0.0..=1.0).contains(&self.random_action_prob)
        {
            return bad("noise, weights, margin, learning_rate and tau_init must be finite and ≥ 0".into());
        }
        Ok(())
    }

    /// Applies `KEY=VALUE` overrides through the one override path (VALUE read as YAML, e.g.
    /// `projection_arch=[64]`); unknown keys are refused with the list of known ones.
    pub fn apply_overrides(&mut self, overrides: &[String]) -> Result<()> {
        for o in overrides {
            let (k, v) = parse_override(o)?;
            if !set_field(self, &k, &v)? {
                return Err(hp_error(format!(
                    "unknown distillation key `{k}` (known: {})",
                    field_names(self).join(", ")
                )));
            }
        }
        Ok(())
    }
}

/// `config.distill` of a `shared_pw_net` checkpoint: where the model came from and how.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DistillInfo {
    /// The teacher checkpoint as given on the command line.
    pub teacher: String,
    pub teacher_algo: Algo,
    pub teacher_step: u64,
    pub teacher_seed: u64,
    pub hyperparams: DistillHyperparams,
    pub collected_states: usize,
    pub collection_episodes: usize,
    pub train_states: usize,
    pub val_states: usize,
    /// Gradient steps of both stages.
    pub gradient_steps: u64,
    /// Mean squared action deviation from the teacher in [-1, 1] on the training and held-out
    /// states, of the exported model (`None` without held-out states).
    pub train_mse: f64,
    pub val_mse: Option<f64>,
    /// The pool prototype each slot selected (argmax of its logits).
    pub slot_assignment: Vec<i64>,
    /// Distinct pool prototypes among them.
    pub distinct_prototypes: usize,
}
