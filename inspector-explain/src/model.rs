//! A loaded model for inference without libtorch: the checkpoint's interpretable tensors
//! (ProtoSAC) or its actor (SAC) as plain f32 arrays, and a forward pass over them.
//!
//! Why not tch: one forward for one state through tch costs ~40 µs of dispatch and autograd
//! bookkeeping, while the arithmetic (3 → 256 → 32 plus 30 prototypes on Pendulum) is ~85k
//! multiply-adds, a few µs; and a process that links libtorch starts at ~400 MB RSS. The
//! explanation server and the reports run on this; a test keeps it equal to the tch model to
//! 1e-5.

use crate::cnn::{features, Cnn, ImageEncoderSpec};
use crate::error::{ExplainError, Result};
use crate::evaluate::Policy;
use crate::model_file::ModelFile;
use inspector_envs::BoxSpace;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The LayerNorm epsilon of f_s's output activation (PyTorch's default).
pub const LAYERNORM_EPS: f32 = 1e-5;
/// Squared distances are clamped to this before the square root, as in the tch model.
const MIN_SQ_DIST: f32 = 1e-30;

/// What a model is, from its checkpoint config.
#[derive(Clone, Debug)]
pub struct ModelInfo {
    pub path: PathBuf,
    pub algo: String,
    pub env_id: String,
    pub observation_space: BoxSpace,
    pub action_space: BoxSpace,
    pub step: u64,
    pub seed: u64,
    /// `best.safetensors` of a run: the evaluation that made it the best model.
    pub evaluation: Option<crate::evaluate::Evaluation>,
    /// Training wall time to this checkpoint, evaluations left out, and the CPU it ran on.
    pub train_seconds: Option<f64>,
    pub train_cpu: Option<String>,
}

/// The part of the checkpoint config that inference needs (serde ignores the rest).
#[derive(Deserialize)]
struct InferenceConfig {
    algo: String,
    env_id: String,
    observation_space: BoxSpace,
    action_space: BoxSpace,
    architecture: ArchitectureView,
    step: u64,
    seed: u64,
    #[serde(default)]
    sim_eps: Option<f64>,
    #[serde(default)]
    hyperparams: Option<HyperparamsView>,
    #[serde(default = "no_normalization")]
    observation_normalization: String,
    #[serde(default)]
    evaluation: Option<crate::evaluate::Evaluation>,
    #[serde(default)]
    train_seconds: Option<f64>,
    #[serde(default)]
    train_cpu: Option<String>,
}

fn no_normalization() -> String {
    "none".into()
}

#[derive(Deserialize)]
struct ArchitectureView {
    actor_net_arch: Vec<usize>,
    #[serde(default)]
    encoder: Option<Vec<LayerView>>,
    /// Image observations: the CNN before the actor's MLP (SAC) or before f_s (ProtoSAC).
    #[serde(default)]
    image_encoder: Option<ImageEncoderSpec>,
}

#[derive(Deserialize)]
struct LayerView {
    input: usize,
    output: usize,
    activation: String,
}

#[derive(Deserialize)]
struct HyperparamsView {
    #[serde(default)]
    use_sde: bool,
}

/// What follows a linear layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    Identity,
    Relu,
    /// tanh((x − mean x) / sqrt(var x + 1e-5)) over the layer's outputs (f_s's last layer).
    LayerNormTanh,
}

/// y = act(W x + b), W stored `[out, in]` as in `torch.nn.Linear`.
#[derive(Clone, Debug)]
pub struct Dense {
    pub n_in: usize,
    pub n_out: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
    pub activation: Activation,
}

impl Dense {
    fn read(
        file: &mut ModelFile,
        prefix: &str,
        n_in: usize,
        n_out: usize,
        activation: Activation,
    ) -> Result<Self> {
        let weight = file.take(&format!("{prefix}.weight"), &[n_out, n_in])?;
        let bias = file.take(&format!("{prefix}.bias"), &[n_out])?;
        Ok(Self { n_in, n_out, weight, bias, activation })
    }

    /// Writes act(W x + b) into `y` (`y.len() == n_out`).
    pub fn forward(&self, x: &[f32], y: &mut [f32]) {
        debug_assert_eq!(x.len(), self.n_in);
        matvec(&self.weight, &self.bias, self.n_in, x, y);
        match self.activation {
            Activation::Identity => {}
            Activation::Relu => y.iter_mut().for_each(|v| *v = v.max(0.0)),
            Activation::LayerNormTanh => {
                let n = y.len() as f32;
                let mean = y.iter().sum::<f32>() / n;
                let var = y.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
                let inv = 1.0 / (var + LAYERNORM_EPS).sqrt();
                y.iter_mut().for_each(|v| *v = ((*v - mean) * inv).tanh());
            }
        }
    }
}

/// y = W x + b for W `[out, in]` row-major: with AVX2 where the CPU has it (decided once, at
/// run time; the build targets baseline x86-64), else with SSE2.
fn matvec(weight: &[f32], bias: &[f32], n_in: usize, x: &[f32], y: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            return unsafe { matvec_avx2(weight, bias, n_in, x, y) };
        }
    }
    matvec_portable(weight, bias, n_in, x, y)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn matvec_avx2(weight: &[f32], bias: &[f32], n_in: usize, x: &[f32], y: &mut [f32]) {
    matvec_portable(weight, bias, n_in, x, y)
}

#[inline(always)]
fn matvec_portable(weight: &[f32], bias: &[f32], n_in: usize, x: &[f32], y: &mut [f32]) {
    for (o, (row, b)) in weight.chunks_exact(n_in).zip(bias).enumerate() {
        y[o] = b + dot(row, x);
    }
}

/// Σ a_i b_i with eight independent accumulators, so the compiler vectorises it.
#[inline(always)]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for j in 0..8 {
            acc[j] += x[j] * y[j];
        }
    }
    let mut s = (acc[0] + acc[4]) + (acc[1] + acc[5]) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

/// Layers applied in order.
#[derive(Clone, Debug)]
pub struct Mlp {
    pub layers: Vec<Dense>,
}

impl Mlp {
    pub fn output_dim(&self) -> usize {
        self.layers.last().map(|l| l.n_out).unwrap_or(0)
    }

    pub fn forward(&self, x: &[f32]) -> Vec<f32> {
        let mut cur = x.to_vec();
        for l in &self.layers {
            let mut next = vec![0f32; l.n_out];
            l.forward(&cur, &mut next);
            cur = next;
        }
        cur
    }
}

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
        let mut distance = Vec::with_capacity(self.n);
        let mut similarity = Vec::with_capacity(self.n);
        for p in self.prototypes.chunks_exact(self.latent_dim) {
            let sq: f32 = p.iter().zip(z).map(|(a, b)| (b - a) * (b - a)).sum();
            let d = sq.max(MIN_SQ_DIST).sqrt();
            distance.push(d);
            similarity.push(((d + 1.0) / (d + self.sim_eps)).ln());
        }
        Similarities { distance, similarity }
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
        match &self.head {
            Head::Mixture { tau, .. } => tau.clone(),
            Head::Linear { weight } => (0..self.n)
                .map(|i| (0..self.act_dim).map(|j| weight[j * self.n + i].powi(2)).sum::<f32>().sqrt())
                .collect(),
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
    fn read(file: &mut ModelFile, name: &str, features: usize, act_dim: usize) -> Result<Option<Self>> {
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

/// What kind of network a model is.
#[derive(Clone, Debug)]
pub enum Net {
    Sac(SacNet),
    Proto(ProtoNet),
}

/// A checkpoint loaded for inference.
#[derive(Clone, Debug)]
pub struct Model {
    pub info: ModelInfo,
    /// The checkpoint's whole config, as written.
    pub config: serde_json::Value,
    pub net: Net,
}

impl Model {
    /// Loads the tensors inference needs from a SAC or ProtoSAC checkpoint.
    pub fn load(path: &Path) -> Result<Self> {
        let needed = |name: &str| {
            name.starts_with("actor.latent_pi.")
                || name.starts_with("actor.features_extractor.")
                || name.starts_with("actor.mu")
                || name.starts_with("actor.log_std")
                || name.starts_with("encoder.")
                || matches!(
                    name,
                    "actor.prototypes"
                        | "actor.prediction.weight"
                        | "actor.sde_log_std"
                        | "actor.tau"
                        | "actor.sigma"
                        | "actor.source_states"
                        | "actor.source_steps"
                        | "actor.drift"
                        | "actor.nearest_states"
                )
        };
        let file = ModelFile::read(path, needed)?;
        Self::from_file(file)
    }

    pub fn from_file(mut file: ModelFile) -> Result<Self> {
        let path = file.path.clone();
        let bad = |m: String| ExplainError::checkpoint(&path, m);
        let cfg: InferenceConfig =
            serde_json::from_value(file.config.clone()).map_err(|e| bad(format!("config: {e}")))?;
        if cfg.observation_normalization != "none" {
            return Err(bad(format!(
                "unsupported observation_normalization `{}`",
                cfg.observation_normalization
            )));
        }
        let (od, ad) = (cfg.observation_space.dim(), cfg.action_space.dim());
        if od == 0 || ad == 0 {
            return Err(bad("observation and action spaces must have at least one dimension".into()));
        }
        let image = cfg.architecture.image_encoder.as_ref();
        if let Some(spec) = image {
            if spec.obs_dim() != od {
                return Err(bad(format!(
                    "architecture.image_encoder is {}×{}×{} = {} values, the observations have {od}",
                    spec.height,
                    spec.width,
                    spec.channels,
                    spec.obs_dim()
                )));
            }
        }
        // The MLPs start from the CNN's features for image observations.
        let mlp_in = image.map(|s| s.features_dim).unwrap_or(od);
        let net = match cfg.algo.as_str() {
            "sac" => {
                let features =
                    image.map(|spec| Cnn::read(&mut file, "actor.features_extractor", spec)).transpose()?;
                let mut layers = Vec::new();
                let mut n_in = mlp_in;
                for (k, &h) in cfg.architecture.actor_net_arch.iter().enumerate() {
                    layers.push(Dense::read(
                        &mut file,
                        &format!("actor.latent_pi.{}", 2 * k),
                        n_in,
                        h,
                        Activation::Relu,
                    )?);
                    n_in = h;
                }
                let mu = Dense::read(&mut file, "actor.mu", n_in, ad, Activation::Identity)?;
                let use_sde = cfg.hyperparams.as_ref().is_some_and(|h| h.use_sde);
                let (log_std, sde_log_std) = if use_sde {
                    let sde = SdeLogStd::read(&mut file, "actor.log_std", n_in, ad)?
                        .ok_or_else(|| bad("a gSDE SAC model needs `actor.log_std` [H, A]".into()))?;
                    (None, Some(sde))
                } else {
                    (Some(Dense::read(&mut file, "actor.log_std", n_in, ad, Activation::Identity)?), None)
                };
                Net::Sac(SacNet { features, latent_pi: Mlp { layers }, mu, log_std, sde_log_std })
            }
            algo @ ("protosac" | "shared_pw_net" | "mixture_imitation") => {
                let specs = cfg
                    .architecture
                    .encoder
                    .as_ref()
                    .ok_or_else(|| bad("config has no architecture.encoder".into()))?;
                let sim_eps = cfg.sim_eps.ok_or_else(|| bad("config has no sim_eps".into()))? as f32;
                let cnn =
                    image.map(|spec| Cnn::read(&mut file, "encoder.features_extractor", spec)).transpose()?;
                let mut layers = Vec::new();
                let mut n_in = mlp_in;
                for (k, l) in specs.iter().enumerate() {
                    let act = match l.activation.as_str() {
                        "relu" => Activation::Relu,
                        "layernorm_tanh" => Activation::LayerNormTanh,
                        "identity" | "none" => Activation::Identity,
                        other => return Err(bad(format!("encoder layer {k}: unknown activation `{other}`"))),
                    };
                    if l.input != n_in {
                        return Err(bad(format!(
                            "encoder layer {k} takes {} inputs, the previous layer gives {n_in}",
                            l.input
                        )));
                    }
                    layers.push(Dense::read(&mut file, &format!("encoder.{k}"), l.input, l.output, act)?);
                    n_in = l.output;
                }
                if layers.is_empty() {
                    return Err(bad("architecture.encoder is empty".into()));
                }
                let h = n_in;
                let n = file
                    .tensors
                    .get("actor.prototypes")
                    .map(|t| t.shape.first().copied().unwrap_or(0))
                    .ok_or_else(|| bad("missing tensor `actor.prototypes`".into()))?;
                if n == 0 {
                    return Err(bad("the model has no prototypes".into()));
                }
                let prototypes = file.take("actor.prototypes", &[n, h])?;
                let head = if algo == "shared_pw_net" {
                    if !file.tensors.contains_key("actor.prediction.weight")
                        && file.tensors.contains_key("actor.tau")
                    {
                        return Err(bad(
                            "a `shared_pw_net` checkpoint with a mixture head (τ, μ, σ) from an \
                             older `protosac distill`: distil it again (eq. 9's `actor.prediction.weight`), \
                             or set its config's algo to `mixture_imitation`"
                                .into(),
                        ));
                    }
                    let weight = file.take("actor.prediction.weight", &[ad, n])?;
                    if weight.iter().any(|w| !w.is_finite()) {
                        return Err(bad("actor.prediction.weight must be finite".into()));
                    }
                    Head::Linear { weight }
                } else {
                    let tau = file.take("actor.tau", &[n])?;
                    let mu = file.take("actor.mu", &[n, ad])?;
                    let sigma = file.take("actor.sigma", &[n, ad])?;
                    if tau.iter().any(|t| !t.is_finite() || *t < 0.0)
                        || sigma.iter().any(|s| !s.is_finite() || *s <= 0.0)
                    {
                        return Err(bad(
                            "actor.tau must be finite and ≥ 0 and actor.sigma finite and > 0".into()
                        ));
                    }
                    Head::Mixture { tau, mu, sigma }
                };
                let use_sde = cfg.hyperparams.as_ref().is_some_and(|h| h.use_sde);
                // A distilled model acts deterministically: its teacher's gSDE is not its own.
                let sde_log_std = if use_sde && algo == "protosac" {
                    Some(SdeLogStd::read(&mut file, "actor.sde_log_std", h, ad)?.ok_or_else(|| {
                        bad("a gSDE ProtoSAC model needs `actor.sde_log_std` [H, A]".into())
                    })?)
                } else {
                    None
                };
                Net::Proto(ProtoNet {
                    cnn,
                    encoder: Mlp { layers },
                    n,
                    latent_dim: h,
                    act_dim: ad,
                    prototypes,
                    head,
                    sde_log_std,
                    sim_eps,
                    source_states: file.take_optional("actor.source_states", &[n, od])?,
                    source_steps: file.take_optional("actor.source_steps", &[n])?,
                    drift: file.take_optional("actor.drift", &[n])?,
                    nearest_states: file.take_optional("actor.nearest_states", &[n, od])?,
                })
            }
            other => return Err(bad(format!("unsupported algo `{other}`"))),
        };
        let info = ModelInfo {
            path: path.clone(),
            algo: cfg.algo,
            env_id: cfg.env_id,
            observation_space: cfg.observation_space,
            action_space: cfg.action_space,
            step: cfg.step,
            seed: cfg.seed,
            evaluation: cfg.evaluation.clone(),
            train_seconds: cfg.train_seconds,
            train_cpu: cfg.train_cpu.clone(),
        };
        Ok(Self { info, config: file.config, net })
    }

    pub fn obs_dim(&self) -> usize {
        self.info.observation_space.dim()
    }

    pub fn act_dim(&self) -> usize {
        self.info.action_space.dim()
    }

    /// The CNN's description for image observations.
    pub fn image_encoder(&self) -> Option<&ImageEncoderSpec> {
        match &self.net {
            Net::Sac(s) => s.features.as_ref().map(|c| &c.spec),
            Net::Proto(p) => p.cnn.as_ref().map(|c| &c.spec),
        }
    }

    pub fn proto(&self) -> Option<&ProtoNet> {
        match &self.net {
            Net::Proto(p) => Some(p),
            Net::Sac(_) => None,
        }
    }

    /// The prototype network, or an error saying that `what` needs prototypes.
    pub fn require_proto(&self, what: &str) -> Result<&ProtoNet> {
        self.proto().ok_or_else(|| {
            ExplainError::invalid(format!(
                "{} is a {} model; {what} needs prototypes",
                self.info.path.display(),
                self.info.algo
            ))
        })
    }

    pub fn n_prototypes(&self) -> usize {
        self.proto().map(|p| p.n).unwrap_or(0)
    }

    /// How the model's stochastic policy samples.
    pub fn distribution(&self) -> Distribution {
        match &self.net {
            Net::Sac(s) => s.distribution(),
            Net::Proto(p) => p.distribution(),
        }
    }

    /// Checks that `state` is an observation this model takes: the right length, finite.
    pub fn check_state(&self, state: &[f32]) -> Result<()> {
        if state.len() != self.obs_dim() {
            return Err(ExplainError::invalid(format!(
                "state has {} values, {} observations have {}",
                state.len(),
                self.info.env_id,
                self.obs_dim()
            )));
        }
        if let Some(i) = state.iter().position(|v| !v.is_finite()) {
            return Err(ExplainError::invalid(format!(
                "state value {i} is {}, not a finite number",
                state[i]
            )));
        }
        Ok(())
    }
}

/// A prototype policy restricted to some prototypes (pruning).
pub struct Masked<'a> {
    pub net: &'a ProtoNet,
    pub keep: &'a [bool],
    pub obs_dim: usize,
}

impl Policy for Masked<'_> {
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    fn act_dim(&self) -> usize {
        self.net.act_dim
    }
    fn deterministic_actions(&self, obs: &[f32], n: usize) -> Vec<f32> {
        let mut out = Vec::with_capacity(n * self.net.act_dim);
        for s in obs.chunks_exact(self.obs_dim).take(n) {
            let sims = self.net.similarities(&self.net.latent(s));
            out.extend(self.net.action(&sims, Some(self.keep)));
        }
        out
    }
}

impl Policy for Model {
    fn obs_dim(&self) -> usize {
        Model::obs_dim(self)
    }
    fn act_dim(&self) -> usize {
        Model::act_dim(self)
    }
    fn deterministic_actions(&self, obs: &[f32], n: usize) -> Vec<f32> {
        let od = self.obs_dim();
        let mut out = Vec::with_capacity(n * self.act_dim());
        for s in obs.chunks_exact(od).take(n) {
            match &self.net {
                Net::Sac(net) => out.extend(net.forward(s).mean.iter().map(|m| m.tanh())),
                Net::Proto(net) => {
                    let sims = net.similarities(&net.latent(s));
                    out.extend(net.action(&sims, None));
                }
            }
        }
        out
    }
}
