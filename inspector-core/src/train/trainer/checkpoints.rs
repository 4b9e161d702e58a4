//! The checkpoints a run writes: the config each carries ([`checkpoint_config`]) and the
//! [`Saver`] that writes `agent.safetensors` (latest) and `checkpoints/step_N.safetensors`.

use super::options::TrainOptions;
use crate::checkpoint::{self, Algo, CheckpointConfig, FORMAT_VERSION};
use crate::envs::BoxSpace;
use crate::error::{CoreError, Result};
use crate::train::agent::Agent;
use crate::train::replay_buffer::ReplayBuffer;
use std::path::PathBuf;
use tch::Tensor;

/// The config a checkpoint of `agent`, trained with `opts`, carries at `step`.
pub fn checkpoint_config(
    opts: &TrainOptions,
    agent: &dyn Agent,
    obs_space: &BoxSpace,
    act_space: &BoxSpace,
    step: u64,
    episodes: u64,
) -> CheckpointConfig {
    let is_proto = agent.algo() == Algo::ProtoSac;
    CheckpointConfig {
        format_version: FORMAT_VERSION,
        algo: agent.algo(),
        env_id: opts.env_id.clone(),
        observation_space: obs_space.clone(),
        action_space: act_space.clone(),
        architecture: agent.architecture(),
        hyperparams: opts.hyperparams.clone(),
        step,
        updates: agent.n_updates(),
        episodes,
        seed: opts.seed,
        ent_coef: agent.ent_coef(),
        created_by: format!("protosac {}", env!("CARGO_PKG_VERSION")),
        sim_eps: is_proto.then_some(opts.proto.sim_eps),
        protosac: is_proto.then(|| opts.proto.clone()),
        distill: None,
        observation_normalization: "none".into(),
        evaluation: None,
        train_seconds: None,
        train_cpu: None,
    }
}

/// A checkpoint as [`Saver::save`] wrote it, kept for an evaluation of that same model.
pub(super) struct Saved {
    pub tensors: Vec<(String, Tensor)>,
    pub config: CheckpointConfig,
    pub step_path: Option<PathBuf>,
}

/// Writes the run's checkpoints into `out_dir`.
pub(super) struct Saver<'a> {
    opts: &'a TrainOptions,
    obs_space: &'a BoxSpace,
    act_space: &'a BoxSpace,
    /// `agent.safetensors`, rewritten at every save.
    pub latest: PathBuf,
    ckpt_dir: PathBuf,
    /// Training time of the checkpoint resumed from; `None` when unknown (see resume.rs).
    prior_train_seconds: Option<f64>,
    cpu: String,
}

impl<'a> Saver<'a> {
    /// Creates `out_dir/checkpoints`.
    pub fn new(
        opts: &'a TrainOptions,
        obs_space: &'a BoxSpace,
        act_space: &'a BoxSpace,
        prior_train_seconds: Option<f64>,
        cpu: String,
    ) -> Result<Self> {
        let ckpt_dir = opts.out_dir.join("checkpoints");
        std::fs::create_dir_all(&ckpt_dir).map_err(|e| CoreError::io(&ckpt_dir, e))?;
        let latest = opts.out_dir.join("agent.safetensors");
        Ok(Self { opts, obs_space, act_space, latest, ckpt_dir, prior_train_seconds, cpu })
    }

    /// Writes `agent.safetensors`, and `checkpoints/step_N.safetensors` when `keep`;
    /// `train_seconds` is this run's training time so far.
    pub fn save(
        &self,
        agent: &dyn Agent,
        buffer: &ReplayBuffer,
        step: u64,
        episodes: u64,
        keep: bool,
        train_seconds: f64,
    ) -> Result<Saved> {
        let mut config = checkpoint_config(self.opts, agent, self.obs_space, self.act_space, step, episodes);
        config.train_seconds = self.prior_train_seconds.map(|s| s + train_seconds);
        config.train_cpu = Some(self.cpu.clone());
        let tensors = agent.state_dict(Some(buffer));
        let bytes = checkpoint::encode(&self.latest, &tensors, &config)?;
        let step_path = keep.then(|| self.ckpt_dir.join(format!("step_{step}.safetensors")));
        if let Some(p) = &step_path {
            checkpoint::write_atomic(p, &bytes)?;
        }
        checkpoint::write_atomic(&self.latest, &bytes)?;
        Ok(Saved { tensors, config, step_path })
    }
}
