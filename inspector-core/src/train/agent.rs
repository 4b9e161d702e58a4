//! What the training loop needs from an algorithm. SAC and ProtoSAC implement [`Agent`]; the
//! loop (`trainer/`) collects experience and calls it, never knowing which one it drives.

use super::replay_buffer::{Batch, ReplayBuffer};
use crate::checkpoint::{Algo, Architecture, TensorMap};
use crate::envs::BoxSpace;
use crate::error::Result;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use tch::Tensor;

/// What [`Agent::manage_prototypes`] sees after every env step.
pub struct PrototypeContext<'a> {
    pub buffer: &'a ReplayBuffer,
    /// Env steps so far.
    pub step: u64,
    /// Episodes finished so far.
    pub episodes: u64,
    /// Whether an episode ended at this step.
    pub episode_ended: bool,
    pub rng: &'a mut ChaCha8Rng,
}

/// One prototype taking a new source state.
#[derive(Clone, Debug, Serialize)]
pub struct PrototypeChange {
    pub index: usize,
    pub old_source_state: Option<Vec<f32>>,
    pub old_source_step: Option<u64>,
    pub new_source_state: Vec<f32>,
    pub new_source_step: u64,
}

/// Structural changes an agent makes to itself while training (logged by the trainer).
#[derive(Clone, Debug, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum AgentEvent {
    /// Prototypes chosen from encoded replay states by eq. 12 (`reason`: start or warm-up end).
    PrototypesInitialised { step: u64, reason: String, changes: Vec<PrototypeChange> },
    /// Low-τ prototypes replaced by the replay states least similar to the set (eq. 12).
    PrototypesReplaced { step: u64, episodes: u64, tau_threshold: f64, changes: Vec<PrototypeChange> },
    /// Prototypes projected onto their nearest encoded replay states.
    PrototypesProjected { step: u64, changes: Vec<PrototypeChange> },
}

pub trait Agent {
    /// `sac` or `protosac`.
    fn algo(&self) -> Algo;
    /// Actions in [-1, 1] for observations [B, obs_dim], without gradients.
    fn act(&self, obs: &Tensor, deterministic: bool) -> Tensor;
    /// One gradient step.
    fn update(&mut self, batch: &Batch) -> UpdateStats;
    fn n_updates(&self) -> u64;
    fn set_n_updates(&mut self, n: u64);
    fn ent_coef(&self) -> f64;
    fn architecture(&self) -> Architecture;
    /// Whether [`Self::update`] runs on a thread pool of the agent's own (then the caller's
    /// thread should keep its torch ops on one thread: `runtime::OneTorchThread`).
    fn updates_on_own_threads(&self) -> bool {
        false
    }
    /// Draws a new gSDE noise matrix (no-op without gSDE).
    fn reset_noise(&mut self) {}
    /// Periodic structural work (prototype initialisation, replacement, projection).
    fn manage_prototypes(&mut self, _ctx: &mut PrototypeContext) -> Vec<AgentEvent> {
        Vec::new()
    }
    /// The prototypes' interpretable values for recordings (τ, μ, σ, mean action in
    /// `action_space` units, usage over recent replay states, sources, drift); `None` for
    /// agents without prototypes. Must not touch any random generator: recording a run
    /// leaves its training unchanged.
    fn prototype_snapshot(
        &self,
        _buffer: &ReplayBuffer,
        _action_space: &BoxSpace,
    ) -> Option<PrototypeSnapshot> {
        None
    }
    /// What an exact continuation needs beyond [`Self::state_dict`] (gSDE's current noise
    /// matrix; ProtoSAC's initialisation flags), for the trainer's `--save-replay-buffer`
    /// sidecar (trainer/run_state.rs).
    fn resume_state(&self) -> Vec<(String, Tensor)> {
        Vec::new()
    }
    /// Takes back what [`Self::resume_state`] gave, after [`Self::load_state_dict`] and
    /// [`Self::set_n_updates`].
    fn load_resume_state(&mut self, _t: &TensorMap) -> Result<()> {
        Ok(())
    }
    /// Every tensor to checkpoint; with the replay buffer, also per-prototype drift.
    fn state_dict(&self, buffer: Option<&ReplayBuffer>) -> Vec<(String, Tensor)>;
    fn load_state_dict(&mut self, t: &TensorMap) -> Result<()>;
}

/// Losses and coefficients of one gradient step.
#[derive(Clone, Copy, Debug, Default)]
pub struct UpdateStats {
    pub critic_loss: f64,
    pub actor_loss: f64,
    /// Whether the actor's parameters stepped (false in ProtoSAC's warm-up, where τ alone
    /// learns from `actor_loss`).
    pub actor_updated: bool,
    pub ent_coef: f64,
    pub ent_coef_loss: f64,
    /// −mean log π over the batch: SB3's entropy estimate.
    pub entropy: f64,
    /// ProtoSAC: L_τ, L_orth and L_ent (eq. 13–15) when τ or the actor was updated.
    pub tau_loss: Option<f64>,
    pub orth_loss: Option<f64>,
    pub ent_loss: Option<f64>,
}

/// Every prototype's interpretable values at one moment (ProtoSAC; `Agent::prototype_snapshot`).
#[derive(Clone, Debug, Default, Serialize)]
pub struct PrototypeSnapshot {
    /// Gradient updates so far.
    pub updates: u64,
    /// τ_i as used in eq. 10 [N].
    pub tau: Vec<f32>,
    /// μ_i before tanh [N][A].
    pub mu: Vec<Vec<f32>>,
    /// σ_i before tanh [N][A].
    pub sigma: Vec<Vec<f32>>,
    /// tanh(μ_i) in env units [N][A]: the action the prototype alone would take.
    pub mean_action: Vec<Vec<f32>>,
    /// Mean P_i (eq. 10) over the most recent replay states [N] (empty before any).
    pub usage: Vec<f32>,
    /// How many recent states `usage` averages over.
    pub usage_states: usize,
    /// The replay state each prototype was set from (`None` before initialisation) [N][obs].
    pub source_states: Vec<Option<Vec<f32>>>,
    /// The env step of that state [N].
    pub source_steps: Vec<Option<u64>>,
    /// Distance in latent space to the nearest encoded replay state [N] (`None` without data).
    pub drift: Option<Vec<f32>>,
}
