//! `--resume`: the checked checkpoint an agent continues from, and where the loop's counters
//! start again (SB3's `reset_num_timesteps=False`).

use super::options::TrainOptions;
use crate::checkpoint;
use crate::error::{CoreError, Result};
use crate::train::agent::Agent;
use std::path::Path;

/// Where a run starts: a fresh one at zero, a resumed one where its checkpoint ended.
pub(super) struct Start {
    pub num_timesteps: u64,
    pub episodes: u64,
    /// Training time of the checkpoint resumed from (config.train_seconds); `None` when it
    /// was trained without recording it, so the total is unknown rather than too small.
    pub prior_train_seconds: Option<f64>,
    /// A resumed run has no replay buffer: learn only once it holds this many rows again.
    pub min_buffer: usize,
}

impl Start {
    pub fn fresh() -> Self {
        Self { num_timesteps: 0, episodes: 0, prior_train_seconds: Some(0.0), min_buffer: 1 }
    }
}

/// Loads `path` into `agent` after checking it is the same algorithm, env and architecture.
pub(super) fn resume(path: &Path, opts: &TrainOptions, agent: &mut dyn Agent) -> Result<Start> {
    let (cfg, tensors) = checkpoint::load(path)?;
    checkpoint::expect_algo(path, &cfg, &[agent.algo()])?;
    if cfg.env_id != opts.env_id {
        return Err(CoreError::checkpoint(
            path,
            format!("was trained on {}, not {}", cfg.env_id, opts.env_id),
        ));
    }
    if cfg.architecture != agent.architecture() {
        return Err(CoreError::checkpoint(
            path,
            "network architecture differs from the hyperparameters given",
        ));
    }
    agent.load_state_dict(&tensors)?;
    agent.set_n_updates(cfg.updates);
    let hp = &opts.hyperparams;
    Ok(Start {
        num_timesteps: cfg.step,
        episodes: cfg.episodes,
        prior_train_seconds: if cfg.step == 0 { Some(0.0) } else { cfg.train_seconds },
        min_buffer: hp.batch_size.max(hp.learning_starts),
    })
}
