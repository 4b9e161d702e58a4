//! What a training run is asked for ([`TrainOptions`]), what it reports while it runs
//! ([`TrainProgress`], [`TrainCallback`]) and what it returns ([`TrainSummary`]), with the
//! loop's time per phase ([`PhaseTimes`]).

use crate::checkpoint::{Algo, Evaluation};
use crate::eval::EvalResult;
use crate::hyperparams::{ProtoHyperparams, SacHyperparams};
use crate::record::RecordSpec;
use crate::train::agent::{AgentEvent, UpdateStats};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Instant;
use tch::Device;

pub struct TrainOptions {
    pub env_id: String,
    pub algo: Algo,
    /// Env steps to take in this run (added to a resumed checkpoint's steps, as SB3's
    /// `reset_num_timesteps=False`).
    pub steps: usize,
    pub seed: u64,
    pub out_dir: PathBuf,
    pub hyperparams: SacHyperparams,
    /// ProtoSAC's own hyperparameters (ignored by SAC).
    pub proto: ProtoHyperparams,
    pub device: Device,
    /// Write `checkpoints/step_N.safetensors` every this many env steps (0: only at the end).
    pub checkpoint_every: usize,
    /// Evaluate every this many env steps (0: only at the end), as SB3's `EvalCallback`.
    pub eval_freq: usize,
    /// Deterministic episodes of each evaluation, the periodic ones and the final one
    /// (0: no evaluation at all).
    pub eval_episodes: usize,
    pub resume: Option<PathBuf>,
    /// Set by the caller (e.g. on Ctrl-C) to stop after the current step and save.
    pub stop: Arc<AtomicBool>,
    /// Recordings to write into `out_dir` ([`RecordSpec::default`]: MCAP and Rerun).
    pub record: RecordSpec,
    /// Exact resume: the sidecars a run writes and the step count it ends at.
    pub state: StateOptions,
}

/// What a run saves to be continued exactly (`--save-replay-buffer`, `--resume auto`), and
/// where it ends. The sidecar: run_state.rs; the rules: docs/checkpoint-format.md.
#[derive(Clone, Debug)]
pub struct StateOptions {
    /// Write `checkpoints/step_N.state.safetensors` beside every checkpoint (periodic and final).
    pub every_checkpoint: bool,
    /// Write one beside the checkpoint written when `stop` ends the run early.
    pub on_stop: bool,
    /// Refuse to start (when either of the above is set) if the replay buffer at capacity
    /// would take more bytes than this to save.
    pub max_bytes: u64,
    /// The run's total env steps: it ends when the step count reaches this, fresh or resumed
    /// (`--resume auto`). `None`: a fresh or plainly resumed run takes `steps` more steps,
    /// and one resumed from a sidecar goes on to the target the sidecar holds.
    pub total_steps: Option<u64>,
}

/// The default limit on a saved replay buffer: 4 GiB (every MuJoCo env's 1M-row buffer fits,
/// Humanoid's 2.8 GB included; CarRacing's frames do not: 5.2 GiB at its default 100k rows,
/// 52 GiB at 1M).
pub const DEFAULT_MAX_STATE_BYTES: u64 = 4 << 30;

impl Default for StateOptions {
    fn default() -> Self {
        Self {
            every_checkpoint: false,
            on_stop: false,
            max_bytes: DEFAULT_MAX_STATE_BYTES,
            total_steps: None,
        }
    }
}

impl StateOptions {
    /// Whether any sidecar can be written (so the buffer's size is checked at start).
    pub fn saves(&self) -> bool {
        self.every_checkpoint || self.on_stop
    }
}

impl TrainOptions {
    /// A run of `algo` on `env_id` into `out_dir` with these hyperparameters, and nothing else
    /// asked for: 0 steps, seed 0, the CPU, no periodic checkpoints, no evaluation, no resume,
    /// no recording. Callers set what they need with struct update syntax.
    pub fn new(
        env_id: &str,
        algo: Algo,
        out_dir: PathBuf,
        hyperparams: SacHyperparams,
        proto: ProtoHyperparams,
    ) -> Self {
        Self {
            env_id: env_id.into(),
            algo,
            steps: 0,
            seed: 0,
            out_dir,
            hyperparams,
            proto,
            device: Device::Cpu,
            checkpoint_every: 0,
            eval_freq: 0,
            eval_episodes: 0,
            resume: None,
            stop: Arc::new(AtomicBool::new(false)),
            record: RecordSpec::none(),
            state: StateOptions::default(),
        }
    }
}

/// Evaluation episodes are reset with seeds from `seed + EVAL_SEED_OFFSET` on: apart from the
/// training env's (`seed`), and the same at every evaluation of a run.
pub const EVAL_SEED_OFFSET: u64 = 1_000_000;

/// What a callback sees after every env step.
#[derive(Clone, Debug, Default)]
pub struct TrainProgress {
    pub step: u64,
    pub run_steps: u64,
    pub total_run_steps: u64,
    pub episodes: u64,
    pub last_episode_return: Option<f64>,
    pub updates: u64,
    pub last_update: Option<UpdateStats>,
    /// The loop's time per phase so far (`total_loop` and `other` up to this step's callback),
    /// so that a caller can take the difference over part of a run (e.g. after learning starts).
    pub phases: PhaseTimes,
}

/// Seconds the training loop spent in each phase, so that the time outside the update is
/// accounted for (`protosac-bench throughput` prints it per env step). `other` is what no
/// phase covers: callbacks, monitor.csv, the loop's own bookkeeping.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct PhaseTimes {
    /// Action selection: random warm-up actions or the policy, its tensor conversions included.
    pub act: f64,
    /// `env.step` and `env.reset`.
    pub env_step: f64,
    pub buffer_add: f64,
    /// `buffer.sample` of the batches.
    pub sample: f64,
    /// `agent.update`.
    pub update: f64,
    /// `manage_prototypes`, with its events' logging and recording.
    pub prototypes: f64,
    /// Update statistics, episodes, prototype snapshots and the recorders' ticks.
    pub recording: f64,
    /// Checkpoints and evaluations written during the loop.
    pub checkpoints_eval: f64,
    /// The whole loop.
    pub total_loop: f64,
    /// `total_loop` less the phases above.
    pub other: f64,
}

/// Runs `f`, adding its wall time to `slot` (a field of [`PhaseTimes`]; ~20 ns a call).
pub(super) fn time<T>(slot: &mut f64, f: impl FnOnce() -> T) -> T {
    let t = Instant::now();
    let out = f();
    *slot += t.elapsed().as_secs_f64();
    out
}

impl PhaseTimes {
    /// Sets `total_loop` (the loop's wall time so far) and `other` from it.
    pub fn close(&mut self, total_loop: f64) {
        self.total_loop = total_loop;
        self.other = total_loop - self.phases().iter().map(|(_, s)| s).sum::<f64>();
    }

    /// The timed phases (not `total_loop` or `other`), by name.
    pub fn phases(&self) -> [(&'static str, f64); 8] {
        [
            ("update", self.update),
            ("act", self.act),
            ("env_step", self.env_step),
            ("buffer_add", self.buffer_add),
            ("sample", self.sample),
            ("prototypes", self.prototypes),
            ("recording", self.recording),
            ("checkpoints_eval", self.checkpoints_eval),
        ]
    }

    /// Every field's time from `earlier` to `self` (both from the same run).
    pub fn since(&self, earlier: &PhaseTimes) -> PhaseTimes {
        let mut d = PhaseTimes {
            act: self.act - earlier.act,
            env_step: self.env_step - earlier.env_step,
            buffer_add: self.buffer_add - earlier.buffer_add,
            sample: self.sample - earlier.sample,
            update: self.update - earlier.update,
            prototypes: self.prototypes - earlier.prototypes,
            recording: self.recording - earlier.recording,
            checkpoints_eval: self.checkpoints_eval - earlier.checkpoints_eval,
            ..PhaseTimes::default()
        };
        d.close(self.total_loop - earlier.total_loop);
        d
    }
}

pub trait TrainCallback {
    /// Called once the options are validated and the env and agent are built.
    fn on_start(&mut self, _opts: &TrainOptions) {}
    fn on_step(&mut self, _p: &TrainProgress) {}
    fn on_episode(&mut self, _p: &TrainProgress, _episode_return: f64, _length: usize) {}
    fn on_checkpoint(&mut self, _path: &Path) {}
    fn on_eval_start(&mut self, _episodes: usize) {}
    /// After each evaluation, periodic or final.
    fn on_evaluation(&mut self, _e: &Evaluation) {}
    fn on_agent_event(&mut self, _event: &AgentEvent) {}
}

impl TrainCallback for () {}

#[derive(Clone, Debug)]
pub struct TrainSummary {
    pub checkpoint: PathBuf,
    pub steps: u64,
    pub episodes: u64,
    pub episode_returns: Vec<f64>,
    /// Wall time of the training loop, evaluations during it included.
    pub run_seconds: f64,
    /// Env steps per second of training alone (the loop's time less its evaluations').
    pub steps_per_second: f64,
    /// The final model's evaluation.
    pub eval: Option<EvalResult>,
    /// Wall time of the whole call, the final evaluation included.
    pub wall_seconds: f64,
    /// Evaluations run (the final one included) and the wall time they took.
    pub evaluations: usize,
    pub eval_seconds: f64,
    /// The best evaluation of this run so far (`best.safetensors`).
    pub best: Option<Evaluation>,
    pub stopped_early: bool,
    /// The recordings written to the end (a sink that failed is not listed).
    pub recordings: Vec<String>,
    /// The loop's time per phase (`total_loop` is `run_seconds`).
    pub phases: PhaseTimes,
}

impl TrainSummary {
    /// Evaluation's share of the whole call's wall time, in percent.
    pub fn eval_percent(&self) -> f64 {
        100.0 * self.eval_seconds / self.wall_seconds.max(1e-9)
    }
}
