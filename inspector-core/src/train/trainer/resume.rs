//! `--resume`: the checked checkpoint an agent continues from, where the loop's counters
//! start again (SB3's `reset_num_timesteps=False`), and, when the checkpoint has a sidecar
//! (run_state.rs), the rest of the loop's state for an exact continuation. `--resume auto`
//! ([`auto_resume`]) finds a run directory's own newest such checkpoint.

use super::options::TrainOptions;
use super::run_state::{self, RunState};
use crate::checkpoint;
use crate::error::{CoreError, Result};
use crate::explain::sweep::FINISHED_FILE;
use crate::train::agent::Agent;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Where a run starts: a fresh one at zero, a resumed one where its checkpoint ended.
pub(super) struct Start {
    pub num_timesteps: u64,
    pub episodes: u64,
    /// Training time of the checkpoint resumed from (config.train_seconds); `None` when it
    /// was trained without recording it, so the total is unknown rather than too small.
    pub prior_train_seconds: Option<f64>,
    /// A plainly resumed run has no replay buffer: learn only once it holds this many rows
    /// again. 1 for a fresh run and an exact resume.
    pub min_buffer: usize,
    /// The checkpoint's sidecar, read: the continuation is exact.
    pub state: Option<RunState>,
}

impl Start {
    pub fn fresh() -> Self {
        Self { num_timesteps: 0, episodes: 0, prior_train_seconds: Some(0.0), min_buffer: 1, state: None }
    }
}

/// Loads `path` into `agent` after checking it is the same algorithm, env and architecture;
/// with its sidecar, also the agent's extra state, and the sidecar comes back in `state`.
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
    let sidecar = run_state::sidecar_path(path);
    let state = if sidecar.exists() {
        let s = run_state::read(&sidecar)?;
        if (s.num_timesteps, s.episodes) != (cfg.step, cfg.episodes) {
            return Err(CoreError::checkpoint(
                &sidecar,
                format!(
                    "is the state at step {} ({} episodes), its checkpoint is at step {} ({} episodes)",
                    s.num_timesteps, s.episodes, cfg.step, cfg.episodes
                ),
            ));
        }
        if s.buffer.capacity() != opts.hyperparams.buffer_size {
            return Err(CoreError::checkpoint(
                &sidecar,
                format!(
                    "holds a replay buffer of {} rows; the hyperparameters say buffer_size={}",
                    s.buffer.capacity(),
                    opts.hyperparams.buffer_size
                ),
            ));
        }
        agent.load_resume_state(&s.agent)?;
        Some(s)
    } else {
        None
    };
    let hp = &opts.hyperparams;
    Ok(Start {
        num_timesteps: cfg.step,
        episodes: cfg.episodes,
        prior_train_seconds: if cfg.step == 0 { Some(0.0) } else { cfg.train_seconds },
        min_buffer: if state.is_some() { 1 } else { hp.batch_size.max(hp.learning_starts) },
        state,
    })
}

/// `OUT/finished.json`: written when a run reaches its target; its presence means the run is
/// done (`--resume auto` then trains nothing; `protosac sweep` counts the cell done).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Finished {
    pub step: u64,
    pub target_steps: u64,
    /// The final model, relative to the run directory.
    pub checkpoint: String,
    pub eval: Option<FinishedEval>,
    /// Wall time of the run, every resumed part of it included; and its training time.
    pub wall_seconds: f64,
    pub train_seconds: Option<f64>,
}

/// The final model's evaluation in [`Finished`].
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct FinishedEval {
    pub mean: f64,
    pub std: f64,
    pub episodes: usize,
}

/// What `--resume auto` does in a run directory.
#[derive(Debug)]
pub enum AutoResume {
    /// The run finished (`finished.json`): nothing to train.
    Finished(Finished),
    /// Continue exactly from this checkpoint (the newest with a sidecar).
    Continue(PathBuf),
    /// No checkpoint with a sidecar: start the run afresh.
    Fresh,
}

/// Reads `out_dir`: finished, resumable from its newest checkpoint with a sidecar, or fresh.
pub fn auto_resume(out_dir: &Path) -> Result<AutoResume> {
    let finished = out_dir.join(FINISHED_FILE);
    if finished.exists() {
        let text = std::fs::read_to_string(&finished).map_err(|e| CoreError::io(&finished, e))?;
        let f = serde_json::from_str(&text)
            .map_err(|e| CoreError::Invalid(format!("{}: {e}", finished.display())))?;
        return Ok(AutoResume::Finished(f));
    }
    let dir = out_dir.join("checkpoints");
    let newest = run_state::sidecars(&dir)
        .into_iter()
        .rev()
        .map(|(step, _)| dir.join(format!("step_{step}.safetensors")))
        .find(|ckpt| ckpt.exists());
    Ok(newest.map_or(AutoResume::Fresh, AutoResume::Continue))
}

/// Writes `finished.json` atomically.
pub(super) fn write_finished(out_dir: &Path, f: &Finished) -> Result<()> {
    let path = out_dir.join(FINISHED_FILE);
    let text = serde_json::to_string_pretty(f).map_err(|e| CoreError::Invalid(e.to_string()))?;
    checkpoint::write_atomic(&path, format!("{text}\n").as_bytes())
}
