//! A prototype network without libtorch: f_s, the prototype layer (eq. 8) and the prediction
//! layer ([`Head`]): ProtoSAC's mixture (eq. 10–11) or Shared-PW-Net's linear layer (eq. 9);
//! and gSDE's state-dependent std.

use super::dense::Mlp;
use crate::cnn::{features, Cnn};
use crate::error::{ExplainError, Result};
use crate::model_file::ModelFile;
use serde::{Deserialize, Serialize};

/// Squared distances are clamped to this before the square root, as in the tch model.
const MIN_SQ_DIST: f32 = 1e-30;

/// A prototype network from the interpretable tensors: f_s, the prototype layer (eq. 8) and a
/// prediction layer ([`Head`]): ProtoSAC's mixture (eq. 10–11) or Shared-PW-Net's linear
/// layer (eq. 9).
#[derive(Clone, Debug)]
pub struct ProtoNet {
    /// Image observations: the CNN (`encoder.features_extractor`) that f_s's MLP starts from.
    pub cnn: Option<Cnn>,
    pub encoder: Mlp,
    pub n: usize,
    pub latent_dim: usize,
    pub act_dim: usize,
    /// N × H, row-major.
    pub prototypes: Vec<f32>,
    pub head: Head,
    /// gSDE's log std over the latent z, [H, A] or [H, 1] (ProtoSAC trained with `use_sde`):
    /// then the agent samples around μ_z with this noise, not with the σ_i.
    pub sde_log_std: Option<SdeLogStd>,
    pub sim_eps: f32,
    /// N × obs (NaN rows: never set), when the checkpoint has them.
    pub source_states: Option<Vec<f32>>,
    pub source_steps: Option<Vec<f32>>,
    pub drift: Option<Vec<f32>>,
    pub nearest_states: Option<Vec<f32>>,
}

/// Distances and similarities (eq. 8) of one latent to every prototype: the prototype layer.
#[derive(Clone, Debug)]
pub struct Similarities {
    pub distance: Vec<f32>,
    pub similarity: Vec<f32>,
}

impl Similarities {
    /// d_i = ‖z − p_i‖₂ and sim_i = log((d_i + 1)/(d_i + ε)) (eq. 8) of latent `z` [H] to the
    /// prototypes [N × H, row-major]: the prototype layer. ProtoSAC's two-thread training
    /// update computes its forward with this too (inspector-core, `policy/mixture_grad.rs`).
    pub fn of(z: &[f32], prototypes: &[f32], latent_dim: usize, sim_eps: f32) -> Self {
        let n = prototypes.len() / latent_dim;
        let mut distance = Vec::with_capacity(n);
        let mut similarity = Vec::with_capacity(n);
        for p in prototypes.chunks_exact(latent_dim) {
            let sq: f32 = p.iter().zip(z).map(|(a, b)| (b - a) * (b - a)).sum();
            let d = sq.max(MIN_SQ_DIST).sqrt();
            distance.push(d);
            similarity.push(((d + 1.0) / (d + sim_eps)).ln());
        }
        Similarities { distance, similarity }
    }
}

/// The prediction layer's output for one state over the kept prototypes.
#[derive(Clone, Debug)]
pub struct HeadOutput {
    /// Per prototype, summing to 1 over the kept ones (0 for removed ones): P_i of eq. 10
    /// (mixture), or sim_i / Σ sim (linear, the prototype layer's activation as a share).
    /// The most active prototype is its argmax in both cases.
    pub weights: Vec<f32>,
    /// The action before tanh: μ_z (eq. 11) or W·sim (eq. 9).
    pub mean: Vec<f32>,
    /// σ_z = Σ P_i σ_i (eq. 11) for the mixture; `None` for the deterministic linear layer.
    pub std: Option<Vec<f32>>,
}

impl ProtoNet {
    pub fn latent(&self, obs: &[f32]) -> Vec<f32> {
        self.encoder.forward(&features(self.cnn.as_ref(), obs))
    }

    pub fn prototype(&self, i: usize) -> &[f32] {
        &self.prototypes[i * self.latent_dim..(i + 1) * self.latent_dim]
    }

    /// d_i = ‖z − p_i‖₂ and sim_i = log((d_i + 1)/(d_i + ε)) (eq. 8).
    pub fn similarities(&self, z: &[f32]) -> Similarities {
        Similarities::of(z, &self.prototypes, self.latent_dim, self.sim_eps)
    }

    /// The prediction layer over the prototypes with `keep[i]` (all when `None`); how
    /// fidelity, the curves and pruning remove prototypes (see [`Head::output`]).
    pub fn output(&self, sims: &Similarities, keep: Option<&[bool]>) -> HeadOutput {
        self.head.output(&sims.similarity, self.act_dim, keep)
    }

    /// tanh of the prediction: the deterministic action in [-1, 1] of the prototypes in `keep`.
    pub fn action(&self, sims: &Similarities, keep: Option<&[bool]>) -> Vec<f32> {
        self.output(sims, keep).mean.iter().map(|m| m.tanh()).collect()
    }

    /// Prototype i's additive share of the prediction before tanh: P_i·μ_i (eq. 11) or
    /// W_{·i}·sim_i (eq. 9). Over all prototypes they sum to `out.mean`.
    pub fn contribution(&self, i: usize, sims: &Similarities, out: &HeadOutput) -> Vec<f32> {
        match &self.head {
            Head::Mixture { mu, .. } => {
                mu[i * self.act_dim..(i + 1) * self.act_dim].iter().map(|m| out.weights[i] * m).collect()
            }
            Head::Linear { weight } => {
                (0..self.act_dim).map(|j| weight[j * self.n + i] * sims.similarity[i]).collect()
            }
        }
    }

    /// What ranks prototypes in the model itself, independent of a state: τ_i (mixture), or
    /// ‖W_{·i}‖₂, the size of prototype i's column of the prediction layer (linear). Pruning
    /// removes the smallest first and the gallery lists the largest first.
    pub fn importance(&self) -> Vec<f32> {
        (0..self.n).map(|i| self.importance_of(i)).collect()
    }

    /// [`Self::importance`] of prototype `i` alone.
    pub fn importance_of(&self, i: usize) -> f32 {
        match &self.head {
            Head::Mixture { tau, .. } => tau[i],
            Head::Linear { weight } => {
                (0..self.act_dim).map(|j| weight[j * self.n + i].powi(2)).sum::<f32>().sqrt()
            }
        }
    }

    /// The randomisation check's model (Adebayo et al. 2018): what pairs each prototype with
    /// its part in the prediction is permuted by `perm` — τ (mixture), or the prototypes
    /// against their columns of W (linear; permuting W alone would leave the similarities,
    /// and so the most active prototype, unchanged).
    pub fn permuted(&self, perm: &[usize]) -> ProtoNet {
        let mut out = self.clone();
        match &mut out.head {
            Head::Mixture { tau, .. } => {
                let old = tau.clone();
                *tau = perm.iter().map(|&i| old[i]).collect();
            }
            Head::Linear { .. } => {
                out.prototypes = perm.iter().flat_map(|&i| self.prototype(i).to_vec()).collect();
            }
        }
        out
    }

    /// The std the agent samples with at latent `z` under gSDE: sqrt(z²·std² + 1e-6) per
    /// action dimension, SB3's `StateDependentNoiseDistribution` with z as its features.
    pub fn gsde_std(&self, z: &[f32]) -> Option<Vec<f32>> {
        self.sde_log_std.as_ref().map(|s| s.std(z, self.act_dim))
    }

    /// The std of the distribution the agent samples from at this state (see
    /// [`Distribution`]): the gSDE std, σ_z, or none.
    pub fn sampling_std(&self, z: &[f32], out: &HeadOutput) -> Option<Vec<f32>> {
        self.gsde_std(z).or_else(|| out.std.clone())
    }

    /// How this model's stochastic policy samples.
    pub fn distribution(&self) -> Distribution {
        match (&self.head, &self.sde_log_std) {
            (_, Some(_)) => Distribution::Gsde,
            (Head::Mixture { .. }, None) => Distribution::Gaussian,
            (Head::Linear { .. }, None) => Distribution::Deterministic,
        }
    }

    /// Whether the per-prototype σ_i are the Gaussians the agent samples from (no gSDE).
    pub fn sigma_is_sampled(&self) -> bool {
        self.distribution() == Distribution::Gaussian
    }
}

/// How a model's stochastic policy draws actions; what an explanation's `std` means.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Distribution {
    /// u ~ N(mean, std) with the model's own std (SAC's log-std head, ProtoSAC's σ_z).
    Gaussian,
    /// gSDE: u = mean + φ(s)·E with a noise matrix E; std = sqrt(φ(s)²·exp(log_std)² + 1e-6),
    /// φ the actor's last hidden layer (SAC) or the latent z (ProtoSAC).
    Gsde,
    /// No stochastic policy (Shared-PW-Net, an imitation of the teacher's deterministic action).
    Deterministic,
}

/// gSDE's log std [H, cols] (cols = A, or 1 when SB3's `full_std` is off).
#[derive(Clone, Debug)]
pub struct SdeLogStd {
    pub values: Vec<f32>,
    pub cols: usize,
}

/// SB3's epsilon added to the gSDE variance.
const SDE_VARIANCE_EPS: f32 = 1e-6;

impl SdeLogStd {
    pub(crate) fn read(
        file: &mut ModelFile,
        name: &str,
        features: usize,
        act_dim: usize,
    ) -> Result<Option<Self>> {
        let Some(shape) = file.tensors.get(name).map(|t| t.shape.clone()) else {
            return Ok(None);
        };
        let cols = shape.get(1).copied().unwrap_or(0);
        if cols != act_dim && cols != 1 {
            return Err(ExplainError::checkpoint(
                &file.path,
                format!("`{name}` is {shape:?}, expected [{features}, {act_dim}] or [{features}, 1]"),
            ));
        }
        let values = file.take(name, &[features, cols])?;
        if values.iter().any(|v| !v.is_finite()) {
            return Err(ExplainError::checkpoint(&file.path, format!("`{name}` has non-finite values")));
        }
        Ok(Some(Self { values, cols }))
    }

    /// sqrt(Σ_h φ_h² exp(log_std_hj)² + 1e-6) for each action dimension j.
    pub fn std(&self, features: &[f32], act_dim: usize) -> Vec<f32> {
        (0..act_dim)
            .map(|j| {
                let c = if self.cols == 1 { 0 } else { j };
                let var: f32 = features
                    .iter()
                    .enumerate()
                    .map(|(h, f)| f * f * (2.0 * self.values[h * self.cols + c]).exp())
                    .sum();
                (var + SDE_VARIANCE_EPS).sqrt()
            })
            .collect()
    }
}

/// The prediction layer from similarities to the action (before tanh).
#[derive(Clone, Debug)]
pub enum Head {
    /// ProtoSAC, eq. 10–11: P = softmax(τ ⊙ sim), μ_z = Σ P_i μ_i, σ_z = Σ P_i σ_i.
    /// τ [N], μ and σ N × A.
    Mixture { tau: Vec<f32>, mu: Vec<f32>, sigma: Vec<f32> },
    /// Shared-PW-Net / PW-Net, eq. 9: a_j = Σ_i W_ji sim_i, W = `actor.prediction.weight`
    /// [A, N] (torch Linear layout, no bias); the action is tanh(a), as the teacher squashes.
    Linear { weight: Vec<f32> },
}

impl Head {
    /// The prediction over the prototypes with `keep[i]` (all when `None`). Mixture: the
    /// softmax is renormalised over the kept ones; linear: the removed prototypes' terms
    /// W_{·i} sim_i are dropped from eq. 9's sum. With nothing kept the prediction is 0
    /// (action 0), the policy with no prototypes.
    pub fn output(&self, similarity: &[f32], act_dim: usize, keep: Option<&[bool]>) -> HeadOutput {
        let n = similarity.len();
        let kept = |i: usize| keep.is_none_or(|k| k[i]);
        match self {
            Head::Mixture { tau, mu, sigma } => {
                let logit = |i: usize| tau[i] * similarity[i];
                let max = (0..n).filter(|&i| kept(i)).map(logit).fold(f32::NEG_INFINITY, f32::max);
                let mut weights = vec![0f32; n];
                if max.is_finite() {
                    let mut total = 0f64;
                    for i in (0..n).filter(|&i| kept(i)) {
                        let e = ((logit(i) - max) as f64).exp();
                        weights[i] = e as f32;
                        total += e;
                    }
                    weights.iter_mut().for_each(|w| *w = (*w as f64 / total) as f32);
                }
                let mut mean = vec![0f32; act_dim];
                let mut std = vec![0f32; act_dim];
                for (i, &w) in weights.iter().enumerate() {
                    if w == 0.0 {
                        continue;
                    }
                    for j in 0..act_dim {
                        mean[j] += w * mu[i * act_dim + j];
                        std[j] += w * sigma[i * act_dim + j];
                    }
                }
                HeadOutput { weights, mean, std: Some(std) }
            }
            Head::Linear { weight } => {
                let total: f64 = (0..n).filter(|&i| kept(i)).map(|i| similarity[i] as f64).sum();
                let weights = (0..n)
                    .map(|i| if kept(i) && total > 0.0 { (similarity[i] as f64 / total) as f32 } else { 0.0 })
                    .collect();
                let mean = (0..act_dim)
                    .map(|j| (0..n).filter(|&i| kept(i)).map(|i| weight[j * n + i] * similarity[i]).sum())
                    .collect();
                HeadOutput { weights, mean, std: None }
            }
        }
    }
}
