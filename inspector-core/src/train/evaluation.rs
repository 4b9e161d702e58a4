//! Evaluation during training, as SB3's `EvalCallback` and rl-zoo3's `--eval-freq`: every
//! `freq` env steps, and once more at the end, the checkpoint just written runs `episodes`
//! deterministic episodes on env instances of its own, episode k reset with seed `seed + k`
//! (the same seeds every time, so rows compare with each other). Each evaluation is a row of
//! `evaluations.csv`; the best so far (highest mean; a tie keeps the earlier, as SB3) is
//! `best.safetensors`, written atomically with that evaluation in its config. The final model
//! stays `agent.safetensors`: nothing here replaces it.

use crate::checkpoint::{self, CheckpointConfig, Evaluation};
use crate::error::{CoreError, Result};
use crate::eval::{evaluate, load_policy};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;
use tch::{Device, Tensor};

/// The header of `evaluations.csv` and its row: one layout, beside its reader, in
/// inspector-explain (`report::evaluations_csv`).
pub use crate::explain::report::evaluations_csv::{format_row, CSV_HEADER, EVALUATIONS_FILE};

pub struct Evaluator {
    /// Env steps between evaluations (0: only the final one).
    pub freq: u64,
    episodes: usize,
    seed: u64,
    csv: PathBuf,
    best_path: PathBuf,
    /// The best evaluation so far (`best.safetensors`), a resumed run's earlier one included.
    pub best: Option<Evaluation>,
    /// Add rows to an existing `evaluations.csv` (a resumed run) rather than start it anew.
    append: bool,
    last: Option<Evaluation>,
    /// Wall time spent evaluating, and how many evaluations ran.
    pub seconds: f64,
    pub count: usize,
}

impl Evaluator {
    /// Writes into `out_dir`. A resumed run appends to its `evaluations.csv` and keeps its
    /// `best.safetensors` unless a later evaluation beats it; a fresh run starts both anew,
    /// as it does `agent.safetensors`.
    pub fn new(out_dir: &Path, freq: u64, episodes: usize, seed: u64, resumed: bool) -> Self {
        let best_path = out_dir.join("best.safetensors");
        let best =
            resumed.then(|| checkpoint::read_config(&best_path).ok().and_then(|c| c.evaluation)).flatten();
        Self {
            freq,
            episodes,
            seed,
            csv: out_dir.join(EVALUATIONS_FILE),
            best_path,
            best,
            append: resumed,
            last: None,
            seconds: 0.0,
            count: 0,
        }
    }

    pub fn due(&self, step: u64) -> bool {
        self.freq > 0 && step.is_multiple_of(self.freq)
    }

    /// The latest evaluation, if it ran at `step` (so the final one need not run twice).
    pub fn at(&self, step: u64) -> Option<&Evaluation> {
        self.last.as_ref().filter(|e| e.step == step)
    }

    /// Evaluates the checkpoint at `latest`, whose contents are `tensors` and `config`;
    /// `run_seconds` is the run's wall time so far. Appends the row and, when it is the best
    /// so far, writes `best.safetensors` (the same tensors, the evaluation in the config).
    pub fn evaluate(
        &mut self,
        latest: &Path,
        tensors: &[(String, Tensor)],
        config: &CheckpointConfig,
        device: Device,
        run_seconds: f64,
    ) -> Result<Evaluation> {
        let started = Instant::now();
        let policy = load_policy(latest, device)?;
        let r = evaluate(policy.as_ref(), &config.env_id, self.episodes, self.seed)?;
        let e = Evaluation {
            step: config.step,
            mean: r.mean,
            std: r.std,
            episodes: r.returns.len(),
            seed: self.seed,
            returns: r.returns,
            lengths: r.lengths,
        };
        if self.best.as_ref().is_none_or(|best| e.mean > best.mean) {
            let config = CheckpointConfig { evaluation: Some(e.clone()), ..config.clone() };
            checkpoint::write_atomic(
                &self.best_path,
                &checkpoint::encode(&self.best_path, tensors, &config)?,
            )?;
            self.best = Some(e.clone());
        }
        let seconds = started.elapsed().as_secs_f64();
        self.append_row(&e, run_seconds, seconds)?;
        self.seconds += seconds;
        self.count += 1;
        self.last = Some(e.clone());
        Ok(e)
    }

    fn append_row(&mut self, e: &Evaluation, run_seconds: f64, seconds: f64) -> Result<()> {
        let fresh = !self.append || !self.csv.exists();
        let line = format_row(e, run_seconds, seconds);
        // One write per row (O_APPEND): a reader never sees half a row.
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .write(true)
            .append(!fresh)
            .truncate(fresh)
            .open(&self.csv)
            .map_err(|e| CoreError::io(&self.csv, e))?;
        let text = if fresh { format!("{CSV_HEADER}\n{line}\n") } else { format!("{line}\n") };
        f.write_all(text.as_bytes()).map_err(|e| CoreError::io(&self.csv, e))?;
        self.append = true;
        Ok(())
    }
}
