//! Shared-PW-Net (Borzillo et al. 2023), the prototype baseline of the paper's Tables 1–3: a
//! prototype network trained by *imitation* of a pre-trained black-box agent (here one of our
//! SAC checkpoints, the teacher), with prototypes shared across the action outputs and selected
//! automatically (ProtoPool, Rymarczyk et al. 2022). Its prediction layer is the paper's eq. 9,
//! a linear map from the similarities to the actions, exported as `algo = "shared_pw_net"` with
//! `actor.prediction.weight` [A, K]. The other prediction layer, `--hp prediction_layer=mixture`,
//! trains ProtoSAC's eq. 10–11 mixture by imitation instead and is exported as
//! `algo = "mixture_imitation"`: a variant of ours, not the paper's baseline.
//! docs/shared-pw-net.md says what differs from the original method and why.
//!
//! The pieces, in the order [`distill`] runs them:
//! - [`collect`]: run the teacher (deterministic, half of the episodes with exploration noise
//!   for coverage) and label every visited state with the teacher's deterministic action and
//!   its standard deviation;
//! - the encoder: the teacher's frozen actor MLP `latent_pi` (ReLU after each layer, as PW-Net
//!   reuses the black box's encoder), then a learned projection to H dimensions ending in
//!   `layernorm_tanh` (the activation of ProtoSAC's f_s: it keeps distances of order 1, where
//!   eq. 8 discriminates);
//! - a *pool* of M prototypes and K *slots* (ProtoPool): slot k picks one pool prototype by a
//!   straight-through Gumbel-softmax over learnable logits ([`gumbel_softmax`]), hard one-hot in
//!   the forward pass, with the temperature annealed ([`anneal_temperature`]); the slots are
//!   shared by every action dimension;
//! - the prediction layer ([`PredictionLayer`]): eq. 9, a = tanh(W sim(z, p̃)) with W [A, K]
//!   and no bias (PW-Net's), squashed by tanh as the SAC teacher squashes its mean; or the
//!   mixture, per slot τ_k ≥ 0, μ_k and σ_k (fitted to the teacher's std), a = tanh(Σ P_k μ_k);
//! - losses: imitation (MSE to the teacher's action in [-1, 1], the unit of the paper's
//!   fidelity), cluster (every state close to some slot prototype), separation (distinct slot
//!   prototypes at least a margin apart), ProtoPool's slot orthogonality (slots pick different
//!   prototypes) and, for the mixture, a σ fit;
//! - every `project_every` epochs and at the end, ProtoPNet's projection: each pool prototype
//!   moves onto the nearest unclaimed encoded training state ([`SharedPwNet::project`]);
//! - after the last projection, ProtoPNet's last-layer stage: the slots are fixed to their
//!   argmax and only the prediction layer is trained (prototypes and encoder frozen, so they
//!   stay real states: drift 0);
//! - export: one entry per slot (the prototypes the slots selected; the rest of the pool is
//!   dropped), with the source state each was projected onto.

use crate::checkpoint::{self, Architecture, CheckpointConfig, LayerSpec, FORMAT_VERSION};
use crate::envs::make_env;
use crate::error::{CoreError, Result};
use crate::eval::{evaluate_collect, EvalResult, Policy};
use crate::policy::actor::{SacActor, LOG_STD_MAX, LOG_STD_MIN};
use crate::policy::encoders::layernorm_tanh;
use crate::policy::mlp::Linear;
use crate::policy::proto_actor::{linear_prediction, mixture, similarity};
use crate::train::flat_adam::{FlatAdam, FlatParams};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use tch::nn::{self, Init};
use tch::{Device, Kind, Tensor};

/// Episodes that run in lockstep while collecting (one batched teacher forward per step).
/// Each episode has its own reset seed and noise stream, so the data does not depend on it.
const COLLECT_ENVS: usize = 16;
/// Collection episode e is reset with seed `COLLECT_SEED_OFFSET + seed·COLLECT_SEED_STRIDE + e`,
/// away from the seeds 0, 1, … that evaluations use, so the student is not scored on the
/// exact start states it was fitted on.
const COLLECT_SEED_OFFSET: u64 = 1_000_000;
const COLLECT_SEED_STRIDE: u64 = 100_000;
/// SB3's epsilon added to the gSDE variance (the teacher's std under gSDE).
const SDE_VARIANCE_EPS: f64 = 1e-6;
/// Std of the initial slot logits (ProtoPool's slot distributions start nearly uniform).
const SLOT_LOGIT_INIT_STD: f64 = 1.0;
/// Rows per chunk when encoding or scoring the whole data set (bounds memory, not results).
const EVAL_CHUNK: i64 = 4096;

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
    pub fn algo(self) -> &'static str {
        match self {
            PredictionLayer::Linear => "shared_pw_net",
            PredictionLayer::Mixture => "mixture_imitation",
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
        let bad = |m: String| Err(CoreError::Hyperparams(m));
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

    /// Applies `KEY=VALUE` overrides (VALUE parsed as JSON, e.g. `projection_arch=[64]`,
    /// else taken as a string); unknown keys are refused with the list of known ones.
    pub fn apply_overrides(&mut self, overrides: &[String]) -> Result<()> {
        let mut value = serde_json::to_value(&*self).expect("hyperparams serialise");
        let obj = value.as_object_mut().expect("an object");
        for o in overrides {
            let (k, v) = o
                .split_once('=')
                .ok_or_else(|| CoreError::Hyperparams(format!("`{o}`: expected KEY=VALUE")))?;
            let k = k.trim();
            if !obj.contains_key(k) {
                let known: Vec<&str> = obj.keys().map(String::as_str).collect();
                return Err(CoreError::Hyperparams(format!(
                    "unknown distillation key `{k}` (known: {})",
                    known.join(", ")
                )));
            }
            let parsed = serde_json::from_str(v.trim()).unwrap_or(serde_json::Value::String(v.into()));
            obj.insert(k.to_string(), parsed);
        }
        *self = serde_json::from_value(value).map_err(|e| CoreError::Hyperparams(e.to_string()))?;
        Ok(())
    }
}

/// `config.distill` of a `shared_pw_net` checkpoint: where the model came from and how.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DistillInfo {
    /// The teacher checkpoint as given on the command line.
    pub teacher: String,
    pub teacher_algo: String,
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

/// The SAC teacher: its actor, frozen.
pub struct Teacher {
    pub path: PathBuf,
    pub config: CheckpointConfig,
    _vs: nn::VarStore,
    pub actor: SacActor,
    device: Device,
}

impl Teacher {
    /// Loads a `sac` checkpoint's actor through [`crate::eval::SacPolicy`].
    pub fn load(path: &Path, device: Device) -> Result<Self> {
        let crate::eval::SacPolicy { config, _vs: vs, actor, device } =
            crate::eval::SacPolicy::load(path, device)?;
        if actor.latent_pi.layers.is_empty() {
            return Err(CoreError::checkpoint(path, "the teacher's actor has no hidden layer to reuse"));
        }
        // The student reuses `latent_pi` on raw observations; a CNN in front is not carried over.
        if actor.features.is_some() {
            return Err(CoreError::checkpoint(
                path,
                "the teacher takes image observations (a CNN encoder); distilling those is not supported",
            ));
        }
        Ok(Self { path: path.to_path_buf(), config, _vs: vs, actor, device })
    }

    pub fn obs_dim(&self) -> usize {
        self.config.observation_space.dim()
    }

    pub fn act_dim(&self) -> usize {
        self.config.action_space.dim()
    }

    /// The actor's last hidden layer for observations [B, obs] (ReLU after every layer).
    pub fn latent(&self, obs: &Tensor) -> Tensor {
        tch::no_grad(|| self.actor.latent_pi.forward(&obs.to_device(self.device)))
    }

    /// Deterministic actions in [-1, 1] and the std of u (before tanh), both [B, A].
    pub fn act(&self, obs: &Tensor) -> (Tensor, Tensor) {
        tch::no_grad(|| {
            let obs = obs.to_device(self.device);
            let action = self.actor.mode(&obs);
            let std = match &self.actor.sde {
                None => self.actor.dist(&obs).log_std.exp(),
                // SB3 gSDE: var = φ(s)² · std² (+1e-6), φ = the last hidden layer.
                Some(sde) => {
                    let s = sde.log_std.exp();
                    let s = if sde.full_std { s } else { s.expand([-1, self.act_dim() as i64], false) };
                    (self.actor.latent_pi.forward(&obs).square().matmul(&s.square()) + SDE_VARIANCE_EPS)
                        .sqrt()
                }
            };
            (action, std)
        })
    }

    /// The teacher's latent_pi as encoder layers (ReLU after each): weight [out, in], bias.
    pub fn latent_layers(&self) -> Vec<(Tensor, Tensor)> {
        self.actor
            .latent_pi
            .layers
            .iter()
            .map(|l| (l.weight.detach().copy(), l.bias.detach().copy()))
            .collect()
    }
}

impl Policy for Teacher {
    fn obs_dim(&self) -> usize {
        Teacher::obs_dim(self)
    }
    fn act_dim(&self) -> usize {
        Teacher::act_dim(self)
    }
    fn deterministic_actions(&self, obs: &[f32], n: usize) -> Vec<f32> {
        let x = Tensor::from_slice(obs).view([n as i64, self.obs_dim() as i64]);
        to_vec(&self.act(&x).0)
    }
}

/// States visited by the teacher with their labels.
#[derive(Clone, Debug)]
pub struct DistillData {
    pub obs_dim: usize,
    pub act_dim: usize,
    /// N × obs, row-major.
    pub obs: Vec<f32>,
    /// The teacher's deterministic action on each state, N × A in [-1, 1].
    pub actions: Vec<f32>,
    /// The teacher's std of u on each state, N × A.
    pub stds: Vec<f32>,
    /// The collection step (0, 1, …, across episodes) at which each state was seen.
    pub steps: Vec<u64>,
    pub episodes: usize,
}

impl DistillData {
    pub fn len(&self) -> usize {
        self.steps.len()
    }
    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }
    pub fn state(&self, i: usize) -> &[f32] {
        &self.obs[i * self.obs_dim..(i + 1) * self.obs_dim]
    }
}

/// Runs the teacher on `env_id` until `hp.states` states are collected (the last episode may
/// stop early), see [`DistillHyperparams::explore_noise`].
pub fn collect(teacher: &Teacher, env_id: &str, hp: &DistillHyperparams, seed: u64) -> Result<DistillData> {
    let (od, ad) = (teacher.obs_dim(), teacher.act_dim());
    let probe = make_env(env_id)?;
    if probe.observation_space().dim() != od || probe.action_space().dim() != ad {
        return Err(CoreError::Invalid(format!("the teacher's spaces do not match {env_id}")));
    }
    let max_steps = probe.max_episode_steps().max(1);
    let mut data = DistillData {
        obs_dim: od,
        act_dim: ad,
        obs: Vec::with_capacity(hp.states * od),
        actions: Vec::with_capacity(hp.states * ad),
        stds: Vec::with_capacity(hp.states * ad),
        steps: Vec::with_capacity(hp.states),
        episodes: 0,
    };
    let normal = rand_distr_normal();
    while data.len() < hp.states {
        let remaining = hp.states - data.len();
        let n_envs = remaining.div_ceil(max_steps).clamp(1, COLLECT_ENVS);
        struct Running {
            env: Box<dyn crate::envs::Env>,
            obs: Vec<f32>,
            rng: ChaCha8Rng,
            noisy: bool,
        }
        let mut running: Vec<Running> = (0..n_envs)
            .map(|k| {
                let e = (data.episodes + k) as u64;
                let mut env = make_env(env_id)?;
                let obs = env.reset(Some(COLLECT_SEED_OFFSET + seed * COLLECT_SEED_STRIDE + e));
                let rng = ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ e);
                Ok(Running { env, obs, rng, noisy: e % 2 == 1 })
            })
            .collect::<Result<_>>()?;
        data.episodes += n_envs;
        while !running.is_empty() && data.len() < hp.states {
            let flat: Vec<f32> = running.iter().flat_map(|r| r.obs.iter().copied()).collect();
            let x = Tensor::from_slice(&flat).view([running.len() as i64, od as i64]);
            let (a, s) = teacher.act(&x);
            let (a, s) = (to_vec(&a), to_vec(&s));
            let mut still = Vec::with_capacity(running.len());
            for (k, mut r) in running.into_iter().enumerate() {
                if data.len() >= hp.states {
                    break;
                }
                let label = &a[k * ad..(k + 1) * ad];
                data.steps.push(data.len() as u64);
                data.obs.extend_from_slice(&r.obs);
                data.actions.extend_from_slice(label);
                data.stds.extend_from_slice(&s[k * ad..(k + 1) * ad]);
                let mut behaviour = label.to_vec();
                if r.noisy {
                    if r.rng.gen::<f64>() < hp.random_action_prob {
                        behaviour.iter_mut().for_each(|v| *v = r.rng.gen_range(-1.0..=1.0));
                    } else {
                        for v in behaviour.iter_mut() {
                            *v = (*v + (hp.explore_noise * normal(&mut r.rng)) as f32).clamp(-1.0, 1.0);
                        }
                    }
                }
                let step = r.env.step(&r.env.action_space().unscale(&behaviour));
                if !(step.terminated || step.truncated) {
                    r.obs = step.obs;
                    still.push(r);
                }
            }
            running = still;
        }
    }
    Ok(data)
}

/// A standard normal draw by Box–Muller (rand 0.8 without rand_distr).
fn rand_distr_normal() -> impl Fn(&mut ChaCha8Rng) -> f64 {
    |rng: &mut ChaCha8Rng| {
        let u1: f64 = rng.gen_range(f64::MIN_POSITIVE..1.0);
        let u2: f64 = rng.gen();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// Gumbel(0, 1) noise of `shape` from `rng`: g = −log(−log u), u ~ U(0, 1).
pub fn gumbel_noise(shape: [i64; 2], rng: &mut ChaCha8Rng, device: Device) -> Tensor {
    let n = (shape[0] * shape[1]) as usize;
    let g: Vec<f32> = (0..n)
        .map(|_| {
            let u: f64 = rng.gen_range(f64::MIN_POSITIVE..1.0);
            -(-u.ln()).ln() as f32
        })
        .collect();
    Tensor::from_slice(&g).view(shape).to_device(device)
}

/// Gumbel-softmax over the last dimension with ProtoPool's scaling (Rymarczyk et al. 2022,
/// supplement): y = softmax(logits / t + g). Unlike Jang et al.'s softmax((logits + g) / t),
/// the noise counts less as t falls, so annealing t makes the assignment settle on
/// argmax(logits) (at t = 1 both are the same). With `hard`, the forward value is the one-hot
/// of argmax y exactly and the gradient is that of the soft y (straight-through:
/// one_hot + (y − y.detach())), so a slot's prototype is always one pool prototype, never a
/// blend, and the trained function is the exported one.
pub fn gumbel_softmax(logits: &Tensor, gumbel: &Tensor, temperature: f64, hard: bool) -> Tensor {
    let soft = (logits / temperature + gumbel).softmax(-1, Kind::Float);
    if !hard {
        return soft;
    }
    let one_hot = soft.zeros_like().scatter_value(-1, &soft.argmax(-1, true), 1.0);
    one_hot + (&soft - soft.detach())
}

/// The Gumbel temperature of joint epoch `epoch` (0-based) of `epochs`: geometric from
/// `start` (first epoch) to `end` (last epoch), t_e = start·(end/start)^(e/(E−1)).
pub fn anneal_temperature(epoch: usize, epochs: usize, start: f64, end: f64) -> f64 {
    if epochs <= 1 {
        return end;
    }
    let f = (epoch.min(epochs - 1)) as f64 / (epochs - 1) as f64;
    start * (end / start).powf(f)
}

/// Imitation: mean over the batch and the action dimensions of (a_student − a_teacher)², both
/// in [-1, 1] (the unit of the paper's fidelity deviation).
pub fn imitation_loss(student: &Tensor, teacher: &Tensor) -> Tensor {
    (student - teacher).square().mean(Kind::Float)
}

/// Cluster loss (ProtoPNet): every state close to some prototype, mean_b min_k d_bk² for
/// distances [B, K].
pub fn cluster_loss(distance: &Tensor) -> Tensor {
    distance.square().min_dim(1, false).0.mean(Kind::Float)
}

/// Separation loss for regression: distinct slot prototypes at least `margin` apart,
/// mean over pairs k < l with `assignment[k] ≠ assignment[l]` of max(0, margin − ‖p̃_k − p̃_l‖)²
/// (0 with fewer than two distinct prototypes). Slots that picked the same pool prototype are
/// left to the orthogonality loss: their distance is 0 by construction and has no gradient.
pub fn separation_loss(prototypes: &Tensor, assignment: &[i64], margin: f64) -> Tensor {
    let k = assignment.len();
    let mut mask = vec![0f32; k * k];
    let mut pairs = 0usize;
    for a in 0..k {
        for b in a + 1..k {
            if assignment[a] != assignment[b] {
                mask[a * k + b] = 1.0;
                pairs += 1;
            }
        }
    }
    if pairs == 0 {
        return (prototypes * 0.0).sum(Kind::Float);
    }
    let mask = Tensor::from_slice(&mask).view([k as i64, k as i64]).to_device(prototypes.device());
    let (d, _) = similarity(prototypes, prototypes, 1e-4);
    ((-d + margin).relu().square() * mask).sum(Kind::Float) / pairs as f64
}

/// ProtoPool's orthogonality of the slots: mean over pairs k ≠ l of ⟨q_k, q_l⟩ with
/// q_k = softmax(logits_k) (noise-free); 0 when the slots put their mass on different
/// prototypes, 1 when two slots pick the same one surely.
pub fn slot_orthogonality_loss(slot_logits: &Tensor) -> Tensor {
    let k = slot_logits.size()[0];
    if k < 2 {
        return (slot_logits * 0.0).sum(Kind::Float);
    }
    let q = slot_logits.softmax(-1, Kind::Float);
    let gram = q.matmul(&q.tr());
    let off = gram.sum(Kind::Float) - gram.diagonal(0, 0, 1).sum(Kind::Float);
    off / (k * (k - 1)) as f64
}

/// σ fit: mean of (log σ_z − log σ_teacher)² with σ_z = Σ_k P_k σ_k and P detached, so the
/// fit moves σ_k only and never the action.
pub fn sigma_loss(weights: &Tensor, sigma: &Tensor, teacher_std: &Tensor) -> Tensor {
    (weights.detach().matmul(sigma).log() - teacher_std.log()).square().mean(Kind::Float)
}

/// What one projection did to pool prototype `pool_index`.
#[derive(Clone, Debug, Serialize)]
pub struct Projection {
    pub pool_index: usize,
    /// The data row it now equals.
    pub row: usize,
    /// ‖p_old − z_row‖₂: how far it moved.
    pub moved: f32,
}

/// The trainable network on top of the teacher's latent.
pub struct SharedPwNet {
    _vs: nn::VarStore,
    /// The learned projection: ReLU between layers, `layernorm_tanh` after the last.
    pub projection: Vec<Linear>,
    /// The pool P: [M, H].
    pub pool: Tensor,
    /// Slot logits: [K, M].
    pub slot_logits: Tensor,
    /// τ_k = softplus(τ̃_k): [K].
    pub tau_raw: Tensor,
    /// μ_k: [K, A], the regression head's per-slot action values (before tanh).
    pub mu: Tensor,
    /// log σ_k: [K, A].
    pub log_sigma: Tensor,
    /// W: [A, K], eq. 9's prediction layer (torch Linear layout, no bias).
    pub prediction: Tensor,
    pub layer: PredictionLayer,
    pub sim_eps: f64,
    /// The data row each pool prototype was last projected onto (`None`: not yet).
    pub pool_sources: Vec<Option<usize>>,
}

impl SharedPwNet {
    /// A fresh network over teacher latents of width `input_dim` (uses torch's global RNG for
    /// the initial weights; [`distill`] seeds it).
    pub fn new(input_dim: i64, act_dim: i64, hp: &DistillHyperparams, device: Device) -> Self {
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let mut fan_in = input_dim;
        let mut projection = Vec::new();
        for (k, &h) in hp.projection_arch.iter().chain(std::iter::once(&hp.latent_dim)).enumerate() {
            projection.push(Linear::new(&(&root / "projection"), &k.to_string(), fan_in, h));
            fan_in = h;
        }
        let (m, k, h) = (hp.pool_size, hp.n_prototypes, hp.latent_dim);
        // Placeholders until `init_pool` puts the pool on encoded training states.
        let pool = root.var("pool", &[m, h], Init::Randn { mean: 0.0, stdev: 0.5 });
        // A mild random preference per slot at first; the Gumbel noise still explores.
        let slot_logits =
            root.var("slot_logits", &[k, m], Init::Randn { mean: 0.0, stdev: SLOT_LOGIT_INIT_STD });
        let tau_raw = root.var("tau_raw", &[k], Init::Const(inverse_softplus(hp.tau_init.max(1e-3))));
        let mu = root.var("mu", &[k, act_dim], Init::Randn { mean: 0.0, stdev: 0.1 });
        let log_sigma = root.var("log_sigma", &[k, act_dim], Init::Const(0.0));
        let prediction =
            root.var("prediction", &[act_dim, k], Init::Randn { mean: 0.0, stdev: hp.prediction_init_std });
        Self {
            _vs: vs,
            projection,
            pool,
            slot_logits,
            tau_raw,
            mu,
            log_sigma,
            prediction,
            layer: hp.prediction_layer,
            sim_eps: hp.sim_eps,
            pool_sources: vec![None; m as usize],
        }
    }

    pub fn n_slots(&self) -> i64 {
        self.slot_logits.size()[0]
    }

    pub fn pool_size(&self) -> i64 {
        self.pool.size()[0]
    }

    /// z = layernorm_tanh(projection(h)) for teacher latents h [B, F].
    pub fn encode(&self, h: &Tensor) -> Tensor {
        let n = self.projection.len();
        let mut x = h.shallow_clone();
        for (k, l) in self.projection.iter().enumerate() {
            x = l.forward(&x);
            x = if k + 1 < n { x.relu() } else { layernorm_tanh(&x) };
        }
        x
    }

    /// τ ≥ 0 as used in eq. 10.
    pub fn tau(&self) -> Tensor {
        self.tau_raw.softplus()
    }

    /// σ_k > 0 (the same range as SAC's std).
    pub fn sigma(&self) -> Tensor {
        self.log_sigma.clamp(LOG_STD_MIN, LOG_STD_MAX).exp()
    }

    /// The pool prototype each slot selects without noise: argmax of its logits.
    pub fn assignment(&self) -> Vec<i64> {
        to_i64(&self.slot_logits.detach().argmax(-1, false))
    }

    /// The one-hot [K, M] of [`Self::assignment`].
    pub fn assignment_matrix(&self) -> Tensor {
        let idx = self.slot_logits.detach().argmax(-1, true);
        self.slot_logits.detach().zeros_like().scatter_value(-1, &idx, 1.0)
    }

    /// p̃ = Q P: the slot prototypes [K, H] for an assignment Q [K, M].
    pub fn slot_prototypes(&self, q: &Tensor) -> Tensor {
        q.matmul(&self.pool)
    }

    /// Eq. 8 and the prediction layer over the slot prototypes of assignment Q for latents
    /// z [B, H].
    pub fn forward(&self, z: &Tensor, q: &Tensor) -> StudentOutput {
        self.predict(z, &self.slot_prototypes(q))
    }

    /// Eq. 8 and the prediction layer over given slot prototypes [K, H].
    pub fn predict(&self, z: &Tensor, prototypes: &Tensor) -> StudentOutput {
        match self.layer {
            PredictionLayer::Linear => {
                let (distance, _, weights, mean) =
                    linear_prediction(z, prototypes, &self.prediction, self.sim_eps, None);
                StudentOutput { distance, weights, mean }
            }
            PredictionLayer::Mixture => {
                let o = mixture(z, prototypes, &self.tau(), &self.mu, &self.sigma(), self.sim_eps, None);
                StudentOutput { distance: o.distance, weights: o.weights, mean: o.mean }
            }
        }
    }

    /// The σ fit's loss: the mixture's σ_z against the teacher's std, P detached (none for the
    /// linear layer, which has no σ).
    fn sigma_fit(&self, out: &StudentOutput, teacher_std: &Tensor) -> Option<Tensor> {
        (self.layer == PredictionLayer::Mixture).then(|| sigma_loss(&out.weights, &self.sigma(), teacher_std))
    }

    /// The representation (learning rate `learning_rate`): the projection and the pool.
    pub fn body_parameters(&self) -> Vec<Tensor> {
        let mut v: Vec<Tensor> =
            self.projection.iter().flat_map(|l| [l.weight.shallow_clone(), l.bias.shallow_clone()]).collect();
        v.push(self.pool.shallow_clone());
        v
    }

    /// The prediction layer alone (the last-layer stage): W, or τ̃, μ, log σ.
    pub fn head_parameters(&self) -> Vec<Tensor> {
        match self.layer {
            PredictionLayer::Linear => vec![self.prediction.shallow_clone()],
            PredictionLayer::Mixture => {
                vec![self.tau_raw.shallow_clone(), self.mu.shallow_clone(), self.log_sigma.shallow_clone()]
            }
        }
    }

    /// Puts the pool on M distinct training latents drawn at random (as eq. 12 starts
    /// ProtoSAC's prototypes on real states), recording the rows.
    pub fn init_pool(&mut self, latents: &Tensor, rows: &[usize], rng: &mut ChaCha8Rng) {
        let m = self.pool_size() as usize;
        let picks: Vec<usize> = rand::seq::index::sample(rng, rows.len(), m).into_vec();
        tch::no_grad(|| {
            for (j, &b) in picks.iter().enumerate() {
                self.pool.get(j as i64).copy_(&latents.get(b as i64));
                self.pool_sources[j] = Some(rows[b]);
            }
        });
    }

    /// ProtoPNet's projection: each pool prototype moves onto the nearest *unclaimed* training
    /// latent (`latents` [N, H] are the encodings of data rows `rows`). Prototypes are served
    /// in order of their nearest distance, so two prototypes never land on the same state and
    /// the one nearest to a contested state gets it.
    pub fn project(&mut self, latents: &Tensor, rows: &[usize]) -> Vec<Projection> {
        let (m, n) = (self.pool_size() as usize, rows.len());
        assert!(n >= m, "{n} states cannot hold {m} distinct prototypes");
        let d = tch::no_grad(|| similarity(&self.pool.detach(), latents, self.sim_eps).0);
        let d = to_vec(&d);
        let nearest = |j: usize, taken: &[bool]| {
            (0..n)
                .filter(|&b| !taken[b])
                .min_by(|&a, &b| d[j * n + a].total_cmp(&d[j * n + b]))
                .expect("a free state")
        };
        let free = vec![false; n];
        let mut order: Vec<usize> = (0..m).collect();
        let first: Vec<f32> = (0..m).map(|j| d[j * n + nearest(j, &free)]).collect();
        order.sort_by(|&a, &b| first[a].total_cmp(&first[b]).then(a.cmp(&b)));
        let mut taken = free;
        let mut out = Vec::with_capacity(m);
        tch::no_grad(|| {
            for &j in &order {
                let b = nearest(j, &taken);
                taken[b] = true;
                self.pool.get(j as i64).copy_(&latents.get(b as i64));
                self.pool_sources[j] = Some(rows[b]);
                out.push(Projection { pool_index: j, row: rows[b], moved: d[j * n + b] });
            }
        });
        out.sort_by_key(|p| p.pool_index);
        out
    }

    /// For prototypes [K, H]: the nearest of `latents` [N, H] (index into them) and its distance.
    pub fn nearest(&self, prototypes: &Tensor, latents: &Tensor) -> (Vec<i64>, Vec<f32>) {
        tch::no_grad(|| {
            let (d, _) = similarity(&prototypes.detach(), latents, self.sim_eps);
            let (dist, arg) = d.min_dim(1, false);
            (to_i64(&arg), to_vec(&dist))
        })
    }
}

/// The student's output for a batch.
pub struct StudentOutput {
    /// [B, K]: ‖z − p̃_k‖.
    pub distance: Tensor,
    /// [B, K]: P (mixture) or the similarity shares (linear).
    pub weights: Tensor,
    /// [B, A]: the action before tanh.
    pub mean: Tensor,
}

/// One epoch's statistics (both stages).
#[derive(Clone, Debug, Serialize)]
pub struct EpochStats {
    /// `joint` or `head` (the last-layer stage).
    pub stage: &'static str,
    /// 0-based, per stage.
    pub epoch: usize,
    pub epochs: usize,
    /// The Gumbel temperature (the joint stage).
    pub temperature: Option<f64>,
    /// Batch means of the total loss and of each term (unweighted).
    pub loss: f64,
    pub imitation: f64,
    pub cluster: f64,
    pub separation: f64,
    pub orthogonality: f64,
    /// The σ fit (mixture only).
    pub sigma: Option<f64>,
    /// Imitation MSE with the noise-free argmax assignment on the training / held-out rows.
    pub train_mse: f64,
    pub val_mse: Option<f64>,
    pub distinct_prototypes: usize,
    /// Whether the pool was projected at the end of this epoch.
    pub projected: bool,
}

pub struct DistillOptions {
    pub teacher: PathBuf,
    pub out_dir: PathBuf,
    pub seed: u64,
    pub hyperparams: DistillHyperparams,
    pub device: Device,
}

/// What [`distill`] wrote and measured.
#[derive(Clone, Debug, Serialize)]
pub struct DistillSummary {
    pub checkpoint: PathBuf,
    pub info: DistillInfo,
    pub epochs: Vec<EpochStats>,
    pub seconds: f64,
}

/// Two Adam groups with their own learning rates over one backward pass.
struct TwoRates {
    slow: FlatAdam,
    fast: FlatAdam,
    params: Vec<Tensor>,
}

impl TwoRates {
    fn new(slow: Vec<Tensor>, slow_lr: f64, fast: Vec<Tensor>, fast_lr: f64) -> Self {
        let slow = FlatAdam::new(FlatParams::new(slow), slow_lr);
        let fast = FlatAdam::new(FlatParams::new(fast), fast_lr);
        let params = slow.group.params.iter().chain(&fast.group.params).map(|p| p.shallow_clone()).collect();
        Self { slow, fast, params }
    }

    fn step(&mut self, loss: &Tensor) {
        let grads = Tensor::run_backward(&[loss], &self.params, false, false);
        let (a, b) = grads.split_at(self.slow.group.params.len());
        self.slow.step_with_grads(a);
        self.fast.step_with_grads(b);
    }
}

/// The data as tensors on the device, plus the train / validation split.
struct Tensors {
    h: Tensor,
    actions: Tensor,
    stds: Tensor,
    train: Vec<usize>,
    val: Vec<usize>,
}

fn index(t: &Tensor, rows: &[usize]) -> Tensor {
    let idx: Vec<i64> = rows.iter().map(|&r| r as i64).collect();
    t.index_select(0, &Tensor::from_slice(&idx).to_device(t.device()))
}

/// z for data rows `rows`, in chunks.
fn encode_rows(net: &SharedPwNet, h: &Tensor, rows: &[usize]) -> Tensor {
    tch::no_grad(|| {
        let parts: Vec<Tensor> = rows.chunks(EVAL_CHUNK as usize).map(|c| net.encode(&index(h, c))).collect();
        Tensor::cat(&parts, 0)
    })
}

/// Imitation MSE of the noise-free argmax model on data rows `rows`.
fn hard_mse(net: &SharedPwNet, t: &Tensors, rows: &[usize]) -> f64 {
    if rows.is_empty() {
        return f64::NAN;
    }
    tch::no_grad(|| {
        let q = net.assignment_matrix();
        let mut sum = 0.0;
        for c in rows.chunks(EVAL_CHUNK as usize) {
            let out = net.forward(&net.encode(&index(&t.h, c)), &q);
            sum += (out.mean.tanh() - index(&t.actions, c)).square().sum(Kind::Float).double_value(&[]);
        }
        sum / (rows.len() * t.actions.size()[1] as usize) as f64
    })
}

fn distinct(assignment: &[i64]) -> usize {
    let mut a = assignment.to_vec();
    a.sort_unstable();
    a.dedup();
    a.len()
}

/// Distils `opts.teacher` into `opts.out_dir/agent.safetensors` (and `distill.json`, the
/// per-epoch statistics); `on_epoch` sees every epoch as it ends.
pub fn distill(opts: &DistillOptions, on_epoch: &mut dyn FnMut(&EpochStats)) -> Result<DistillSummary> {
    let start = std::time::Instant::now();
    let hp = &opts.hyperparams;
    hp.validate()?;
    tch::manual_seed(opts.seed as i64);
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0xd157_111d);
    let teacher = Teacher::load(&opts.teacher, opts.device)?;
    let env_id = teacher.config.env_id.clone();
    let data = collect(&teacher, &env_id, hp, opts.seed)?;
    let (n, od, ad) = (data.len(), data.obs_dim, data.act_dim);

    // The teacher's latent is frozen: computed once for every state.
    let obs = Tensor::from_slice(&data.obs).view([n as i64, od as i64]).to_device(opts.device);
    let h = teacher.latent(&obs);
    let mut perm: Vec<usize> = (0..n).collect();
    perm.shuffle(&mut rng);
    let n_val = (n as f64 * hp.val_fraction) as usize;
    let (mut val, mut train) = (perm[..n_val].to_vec(), perm[n_val..].to_vec());
    val.sort_unstable();
    train.sort_unstable();
    let t = Tensors {
        h: h.shallow_clone(),
        actions: Tensor::from_slice(&data.actions).view([n as i64, ad as i64]).to_device(opts.device),
        stds: Tensor::from_slice(&data.stds).view([n as i64, ad as i64]).to_device(opts.device),
        train,
        val,
    };

    let mut net = SharedPwNet::new(h.size()[1], ad as i64, hp, opts.device);
    net.init_pool(&encode_rows(&net, &t.h, &t.train), &t.train, &mut rng);
    let (k, m) = (net.n_slots(), net.pool_size());
    let mut stats = Vec::new();
    let mut gradient_steps = 0u64;

    // Stage 1: joint training with Gumbel slots and periodic projection; the prediction
    // layer and the slot logits learn at `head_learning_rate`, the representation at
    // `learning_rate` (μ_i must reach the teacher's saturated actions, |μ| of several units).
    let mut fast = net.head_parameters();
    fast.push(net.slot_logits.shallow_clone());
    let mut opt = TwoRates::new(net.body_parameters(), hp.learning_rate, fast, hp.head_learning_rate);
    let [t0, t1] = hp.gumbel_temperature;
    for epoch in 0..hp.epochs {
        let temperature = anneal_temperature(epoch, hp.epochs, t0, t1);
        let mut order = t.train.clone();
        order.shuffle(&mut rng);
        let mut sums = [0f64; 6];
        let mut batches = 0usize;
        for batch in order.chunks(hp.batch_size) {
            let q = gumbel_softmax(
                &net.slot_logits,
                &gumbel_noise([k, m], &mut rng, opts.device),
                temperature,
                true,
            );
            let assignment = to_i64(&q.detach().argmax(-1, false));
            let z = net.encode(&index(&t.h, batch));
            let out = net.forward(&z, &q);
            let l_imit = imitation_loss(&out.mean.tanh(), &index(&t.actions, batch));
            let l_clst = cluster_loss(&out.distance);
            let l_sep = separation_loss(&net.slot_prototypes(&q), &assignment, hp.separation_margin);
            let l_orth = slot_orthogonality_loss(&net.slot_logits);
            let l_sigma = net.sigma_fit(&out, &index(&t.stds, batch));
            let mut loss = &l_imit
                + &l_clst * hp.cluster_weight
                + &l_sep * hp.separation_weight
                + &l_orth * hp.orthogonality_weight;
            if let Some(l) = &l_sigma {
                loss += l * hp.sigma_weight;
            }
            opt.step(&loss);
            gradient_steps += 1;
            for (s, l) in sums.iter_mut().zip([&loss, &l_imit, &l_clst, &l_sep, &l_orth]) {
                *s += l.double_value(&[]);
            }
            sums[5] += l_sigma.map(|l| l.double_value(&[])).unwrap_or(0.0);
            batches += 1;
        }
        let last = epoch + 1 == hp.epochs;
        let projected = last || (hp.project_every > 0 && (epoch + 1) % hp.project_every == 0);
        if projected {
            net.project(&encode_rows(&net, &t.h, &t.train), &t.train);
        }
        let s =
            epoch_stats("joint", epoch, hp.epochs, Some(temperature), &sums, batches, &net, &t, projected);
        on_epoch(&s);
        stats.push(s);
    }

    // Stage 2: the last layer (W, or τ, μ, σ) with the slots fixed to their argmax and the
    // prototypes and encoder frozen, so the exported prototypes stay projected (ProtoPNet).
    drop(opt);
    let q = net.assignment_matrix();
    let z_train = encode_rows(&net, &t.h, &t.train);
    let protos = tch::no_grad(|| net.slot_prototypes(&q));
    let mut head = FlatAdam::new(FlatParams::new(net.head_parameters()), hp.head_learning_rate);
    for epoch in 0..hp.head_epochs {
        let mut order: Vec<usize> = (0..t.train.len()).collect();
        order.shuffle(&mut rng);
        let mut sums = [0f64; 6];
        let mut batches = 0usize;
        for batch in order.chunks(hp.batch_size) {
            let rows: Vec<usize> = batch.iter().map(|&i| t.train[i]).collect();
            let out = net.predict(&index(&z_train, batch), &protos);
            let l_imit = imitation_loss(&out.mean.tanh(), &index(&t.actions, &rows));
            let l_sigma = net.sigma_fit(&out, &index(&t.stds, &rows));
            let loss = match &l_sigma {
                Some(l) => &l_imit + l * hp.sigma_weight,
                None => l_imit.shallow_clone(),
            };
            head.backward_step(&loss);
            gradient_steps += 1;
            sums[0] += loss.double_value(&[]);
            sums[1] += l_imit.double_value(&[]);
            sums[5] += l_sigma.map(|l| l.double_value(&[])).unwrap_or(0.0);
            batches += 1;
        }
        let s = epoch_stats("head", epoch, hp.head_epochs, None, &sums, batches, &net, &t, false);
        on_epoch(&s);
        stats.push(s);
    }

    let assignment = net.assignment();
    let train_mse = hard_mse(&net, &t, &t.train);
    let val_mse = (!t.val.is_empty()).then(|| hard_mse(&net, &t, &t.val));
    let info = DistillInfo {
        teacher: opts.teacher.display().to_string(),
        teacher_algo: teacher.config.algo.clone(),
        teacher_step: teacher.config.step,
        teacher_seed: teacher.config.seed,
        hyperparams: hp.clone(),
        collected_states: n,
        collection_episodes: data.episodes,
        train_states: t.train.len(),
        val_states: t.val.len(),
        gradient_steps,
        train_mse,
        val_mse,
        slot_assignment: assignment.clone(),
        distinct_prototypes: distinct(&assignment),
    };
    let tensors = export_tensors(&net, &teacher, &data, &t.h, &t.train);
    let config = export_config(&teacher, hp, &net, &info, opts.seed, n as u64, gradient_steps);
    let checkpoint = opts.out_dir.join("agent.safetensors");
    checkpoint::save(&checkpoint, &tensors, &config)?;
    let summary = DistillSummary { checkpoint, info, epochs: stats, seconds: start.elapsed().as_secs_f64() };
    let log = opts.out_dir.join("distill.json");
    let json = serde_json::to_vec_pretty(&summary).map_err(|e| CoreError::Invalid(e.to_string()))?;
    checkpoint::write_atomic(&log, &json)?;
    Ok(summary)
}

#[allow(clippy::too_many_arguments)]
fn epoch_stats(
    stage: &'static str,
    epoch: usize,
    epochs: usize,
    temperature: Option<f64>,
    sums: &[f64; 6],
    batches: usize,
    net: &SharedPwNet,
    t: &Tensors,
    projected: bool,
) -> EpochStats {
    let b = batches.max(1) as f64;
    EpochStats {
        stage,
        epoch,
        epochs,
        temperature,
        loss: sums[0] / b,
        imitation: sums[1] / b,
        cluster: sums[2] / b,
        separation: sums[3] / b,
        orthogonality: sums[4] / b,
        sigma: (net.layer == PredictionLayer::Mixture).then(|| sums[5] / b),
        train_mse: hard_mse(net, t, &t.train),
        val_mse: (!t.val.is_empty()).then(|| hard_mse(net, t, &t.val)),
        distinct_prototypes: distinct(&net.assignment()),
        projected,
    }
}

/// The encoder's layer list: the teacher's latent_pi (ReLU), the projection's hidden layers
/// (ReLU) and its last layer (`layernorm_tanh`).
fn encoder_spec(teacher: &Teacher, net: &SharedPwNet) -> Vec<LayerSpec> {
    let teacher_layers = teacher.actor.latent_pi.layers.iter().map(|l| (l.weight.size(), "relu"));
    let n = net.projection.len();
    let projection = net
        .projection
        .iter()
        .enumerate()
        .map(|(k, l)| (l.weight.size(), if k + 1 < n { "relu" } else { "layernorm_tanh" }));
    teacher_layers
        .chain(projection)
        .map(|(size, act)| LayerSpec { input: size[1], output: size[0], activation: act.into() })
        .collect()
}

/// The interpretable tensors (docs/checkpoint-format.md) of the exported model, one prototype
/// per slot, plus `distill.pool` and `distill.slot_logits` so the selection can be audited.
fn export_tensors(
    net: &SharedPwNet,
    teacher: &Teacher,
    data: &DistillData,
    h: &Tensor,
    train: &[usize],
) -> Vec<(String, Tensor)> {
    let mut out = Vec::new();
    let mut k = 0;
    for (w, b) in teacher.latent_layers() {
        out.push((format!("encoder.{k}.weight"), w));
        out.push((format!("encoder.{k}.bias"), b));
        k += 1;
    }
    for l in &net.projection {
        out.push((format!("encoder.{k}.weight"), l.weight.detach().copy()));
        out.push((format!("encoder.{k}.bias"), l.bias.detach().copy()));
        k += 1;
    }
    let od = data.obs_dim;
    let assignment = net.assignment();
    let n_slots = assignment.len() as i64;
    let prototypes = tch::no_grad(|| net.slot_prototypes(&net.assignment_matrix()));
    let mut sources = Vec::with_capacity(assignment.len() * od);
    let mut source_steps = Vec::with_capacity(assignment.len());
    for &j in &assignment {
        match net.pool_sources[j as usize] {
            Some(row) => {
                sources.extend_from_slice(data.state(row));
                source_steps.push(data.steps[row] as f32);
            }
            None => {
                sources.extend(std::iter::repeat_n(f32::NAN, od));
                source_steps.push(f32::NAN);
            }
        }
    }
    let z = encode_rows(net, h, train);
    let (arg, drift) = net.nearest(&prototypes, &z);
    let nearest: Vec<f32> = arg.iter().flat_map(|&b| data.state(train[b as usize]).to_vec()).collect();
    out.push(("actor.prototypes".into(), prototypes));
    match net.layer {
        PredictionLayer::Linear => {
            out.push(("actor.prediction.weight".into(), net.prediction.detach().copy()))
        }
        PredictionLayer::Mixture => {
            out.push(("actor.tau".into(), net.tau().detach()));
            out.push(("actor.mu".into(), net.mu.detach().copy()));
            out.push(("actor.sigma".into(), net.sigma().detach()));
        }
    }
    out.push(("actor.source_states".into(), Tensor::from_slice(&sources).view([n_slots, od as i64])));
    out.push(("actor.source_steps".into(), Tensor::from_slice(&source_steps)));
    out.push(("actor.nearest_states".into(), Tensor::from_slice(&nearest).view([n_slots, od as i64])));
    out.push(("actor.drift".into(), Tensor::from_slice(&drift)));
    out.push(("distill.pool".into(), net.pool.detach().copy()));
    out.push(("distill.slot_logits".into(), net.slot_logits.detach().copy()));
    out
}

fn export_config(
    teacher: &Teacher,
    hp: &DistillHyperparams,
    net: &SharedPwNet,
    info: &DistillInfo,
    seed: u64,
    collected: u64,
    gradient_steps: u64,
) -> CheckpointConfig {
    let tc = &teacher.config;
    CheckpointConfig {
        format_version: FORMAT_VERSION,
        algo: hp.prediction_layer.algo().into(),
        env_id: tc.env_id.clone(),
        observation_space: tc.observation_space.clone(),
        action_space: tc.action_space.clone(),
        architecture: Architecture {
            image_encoder: None,
            actor_net_arch: vec![],
            critic_net_arch: vec![],
            n_critics: 0,
            activation: "relu".into(),
            encoder: Some(encoder_spec(teacher, net)),
            action_encoder: None,
            n_prototypes: Some(net.n_slots()),
            latent_dim: Some(hp.latent_dim),
        },
        // The teacher's training hyperparameters: the RL behind this model.
        hyperparams: tc.hyperparams.clone(),
        // Env interaction behind the model: the teacher's training plus the collection.
        step: tc.step + collected,
        updates: gradient_steps,
        episodes: info.collection_episodes as u64,
        seed,
        ent_coef: tc.ent_coef,
        created_by: format!("protosac {}", env!("CARGO_PKG_VERSION")),
        sim_eps: Some(hp.sim_eps),
        protosac: None,
        distill: Some(info.clone()),
        observation_normalization: "none".into(),
        evaluation: None,
        train_seconds: None,
        train_cpu: None,
    }
}

/// Deterministic returns of `student` and the mean squared deviation (in [-1, 1], over action
/// dimensions) between its actions and `teacher`'s on the states the student visits.
pub fn teacher_agreement(
    student: &dyn Policy,
    teacher: &dyn Policy,
    env_id: &str,
    episodes: usize,
    seed: u64,
) -> Result<(EvalResult, f64)> {
    let (r, states) = evaluate_collect(student, env_id, episodes, seed)?;
    let n = states.len() / student.obs_dim();
    let a = student.deterministic_actions(&states, n);
    let b = teacher.deterministic_actions(&states, n);
    let mse = a.iter().zip(&b).map(|(x, y)| ((x - y) as f64).powi(2)).sum::<f64>() / a.len().max(1) as f64;
    Ok((r, mse))
}

fn inverse_softplus(y: f64) -> f64 {
    y.exp_m1().ln()
}

fn to_vec(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(t.detach().to_device(Device::Cpu).to_kind(Kind::Float).flatten(0, -1)).expect("f32")
}

fn to_i64(t: &Tensor) -> Vec<i64> {
    Vec::<i64>::try_from(t.to_device(Device::Cpu).flatten(0, -1)).expect("i64")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overrides_parse_and_refuse_unknown_keys() {
        let mut hp = DistillHyperparams::default();
        hp.apply_overrides(&["pool_size=32".into(), "projection_arch=[64]".into()]).unwrap();
        assert_eq!(hp.pool_size, 32);
        assert_eq!(hp.projection_arch, vec![64]);
        assert!(hp.apply_overrides(&["no_such=1".into()]).is_err());
        assert!(hp.apply_overrides(&["pool_size".into()]).is_err());
        hp.pool_size = 2;
        assert!(hp.validate().is_err());
    }
}
