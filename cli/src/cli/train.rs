//! `protosac train`: trains an agent into `--out`, with a progress bar (steps/s, last episode
//! return, ETA) and a final deterministic evaluation. Ctrl-C stops after the current step and
//! still writes the final checkpoint. SIGTERM and SIGUSR1 (a Slurm preemption or requeue, a
//! Ray job stop) do too, with the state to continue exactly, and exit with [`EXIT_INTERRUPTED`];
//! `--resume auto` continues the directory's own run (docs/checkpoint-format.md).

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use inspector_core::checkpoint::{Algo, Evaluation};
use inspector_core::device::parse_device;
use inspector_core::hyperparams::default_eval_freq;
use inspector_core::hyperparams::{apply_overrides, ProtoHyperparams, SacHyperparams};
use inspector_core::record::RecordSpec;
use inspector_core::train::trainer::{auto_resume, sidecar_path, AutoResume, StateOptions};
use inspector_core::train::{train, AgentEvent, TrainCallback, TrainOptions, TrainProgress};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

#[derive(clap::Args)]
pub struct TrainArgs {
    #[arg(long, default_value = "Pendulum-v1")]
    pub env: String,
    /// `sac` or `protosac` (Shared-PW-Net is distilled: `protosac distill`).
    #[arg(long, default_value = "sac")]
    pub algo: Algo,
    /// Env steps, or `paper` for Table 4's budget (default: the env's `n_timesteps`, shorter
    /// than Table 4's on Pendulum, MountainCar and LunarLander; added to the checkpoint's steps
    /// with --resume).
    #[arg(long)]
    pub steps: Option<super::args::Steps>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Run directory (default: recordings/<env>-<algo>-seed<seed>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Zoo-style YAML (rl-zoo3 `sac.yml` keys), keyed by env id or flat.
    #[arg(long)]
    pub hyperparams: Option<PathBuf>,
    /// Override one hyperparameter, e.g. `--hp learning_rate=3e-4` (repeatable; applied after --hyperparams).
    #[arg(long = "hp", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Also write checkpoints/step_N.safetensors every N env steps (0: only at the end).
    #[arg(long, default_value_t = 0)]
    pub checkpoint_every: usize,
    /// Evaluate every N env steps (and at the end) into evaluations.csv, keeping the best
    /// model as best.safetensors; 0: only at the end (default: the env's step budget / 20).
    #[arg(long)]
    pub eval_freq: Option<usize>,
    /// Deterministic episodes of each evaluation, periodic and final (0: no evaluation).
    #[arg(long, default_value_t = 30)]
    pub eval_episodes: usize,
    /// Continue from a checkpoint: exactly when it has a sidecar (`step_N.state.safetensors`,
    /// from --save-replay-buffer or an interruption), to the run's target (or --steps as the
    /// total); otherwise networks, α and counters only, for --steps more steps. `auto`: this
    /// --out directory's own run from its newest checkpoint with a sidecar, to --steps in all
    /// (fresh when there is none; nothing when finished.json says it is done).
    #[arg(long, value_name = "FILE|auto")]
    pub resume: Option<PathBuf>,
    /// Write the replay buffer and the rest of the loop's state beside every checkpoint
    /// (`checkpoints/step_N.state.safetensors`, the newest kept), so that --resume continues
    /// exactly.
    #[arg(long)]
    pub save_replay_buffer: bool,
    /// Refuse --save-replay-buffer (at start) when the buffer at capacity would take more
    /// than this many GiB to save.
    #[arg(long, default_value_t = 4.0, value_name = "GIB")]
    pub replay_save_limit_gib: f64,
    /// ProtoSAC: number of prototypes N (paper ablations: 10, 20, 30, 60).
    #[arg(long)]
    pub prototypes: Option<i64>,
    /// ProtoSAC ablation: drop L_orth (eq. 14).
    #[arg(long)]
    pub no_orth_loss: bool,
    /// ProtoSAC ablation: drop L_ent (eq. 15).
    #[arg(long)]
    pub no_ent_loss: bool,
    /// ProtoSAC: project prototypes onto their nearest encoded replay states every K updates.
    #[arg(long)]
    pub project_every: Option<u64>,
    /// Recordings in the run directory: `mcap` (run.mcap, Foxglove), `rrd` (run.rrd, Rerun),
    /// both comma-separated, or `none`.
    #[arg(long, default_value = "mcap,rrd")]
    pub record: String,
    /// Record update statistics and prototypes every N gradient updates.
    #[arg(long, default_value_t = 100)]
    pub record_every: u64,
    /// Flush the recordings to disk every S seconds (what a crash can lose).
    #[arg(long, default_value_t = 10.0)]
    pub record_flush_secs: f64,
}

/// Builds the hyperparameters: per-env defaults (rl-zoo3; paper Table 4 for ProtoSAC), then
/// the YAML file, then `--hp` overrides. ProtoSAC keys go to the second value.
pub fn hyperparams(
    env: &str,
    algo: Algo,
    file: Option<&Path>,
    overrides: &[String],
) -> Result<(SacHyperparams, ProtoHyperparams)> {
    let mut hp = SacHyperparams::for_env_algo(env, algo);
    let mut proto = ProtoHyperparams::for_env(env);
    if let Some(f) = file {
        let text = std::fs::read_to_string(f).with_context(|| format!("reading {}", f.display()))?;
        hp.apply_yaml(&text, env, Some(&mut proto)).with_context(|| f.display().to_string())?;
    }
    apply_overrides(&mut hp, &mut proto, overrides)?;
    Ok((hp, proto))
}

struct Bar(ProgressBar);

impl Bar {
    /// A line above the bar; without a terminal (a sweep cell's stdout.log, a Slurm log) the
    /// bar is hidden and would drop it, so it goes to stderr as is.
    fn line(&self, text: String) {
        if self.0.is_hidden() {
            eprintln!("{text}");
        } else {
            self.0.println(text);
        }
    }
}

impl TrainCallback for Bar {
    fn on_start(&mut self, o: &TrainOptions) {
        let resumed = o.resume.as_ref().map(|r| format!(", resuming {}", r.display())).unwrap_or_default();
        let steps = match o.state.total_steps {
            Some(t) => format!("to step {t}"),
            None => format!("for {} steps", o.steps),
        };
        self.line(format!(
            "training {} on {} {steps} (seed {}{resumed}) into {}",
            o.algo,
            o.env_id,
            o.seed,
            o.out_dir.display()
        ));
    }
    fn on_step(&mut self, p: &TrainProgress) {
        // Redrawing costs microseconds; every 32 steps keeps it off the hot path.
        if p.run_steps == 1 {
            // A resumed run's remaining steps.
            self.0.set_length(p.total_run_steps);
        }
        if p.run_steps.is_multiple_of(32) {
            self.0.set_position(p.run_steps);
        }
    }
    fn on_episode(&mut self, p: &TrainProgress, ret: f64, _len: usize) {
        self.0.set_message(format!("ep {} return {ret:.1}", p.episodes));
    }
    fn on_agent_event(&mut self, e: &AgentEvent) {
        let (what, step, n) = match e {
            AgentEvent::PrototypesInitialised { step, changes, .. } => ("initialised", step, changes.len()),
            AgentEvent::PrototypesReplaced { step, changes, .. } => ("replaced", step, changes.len()),
            AgentEvent::PrototypesProjected { step, changes } => ("projected", step, changes.len()),
        };
        self.line(format!("step {step}: {n} prototypes {what} (prototype_events.jsonl)"));
    }
    fn on_evaluation(&mut self, e: &Evaluation) {
        self.line(format!(
            "step {}: eval {:.2} ± {:.2} over {} episodes (evaluations.csv)",
            e.step, e.mean, e.std, e.episodes
        ));
    }
    fn on_eval_start(&mut self, episodes: usize) {
        self.0.finish_and_clear();
        eprintln!("evaluating {episodes} deterministic episodes…");
    }
}

/// The exit status of a run stopped by SIGTERM or SIGUSR1 after writing its checkpoint and
/// state: EX_TEMPFAIL, "interrupted, resumable" (run the same command again).
pub const EXIT_INTERRUPTED: i32 = 75;

pub fn run(a: TrainArgs) -> Result<()> {
    let (hp, mut proto) = hyperparams(&a.env, a.algo, a.hyperparams.as_deref(), &a.overrides)?;
    if let Some(n) = a.prototypes {
        proto.n_prototypes = n;
    }
    proto.orth_loss &= !a.no_orth_loss;
    proto.ent_loss &= !a.no_ent_loss;
    if let Some(k) = a.project_every {
        proto.project_every = k;
    }
    proto.validate()?;
    let steps_given = a.steps.is_some();
    let steps = super::args::Steps::resolve(a.steps, &a.env, hp.n_timesteps)?;
    let eval_freq = a.eval_freq.unwrap_or(default_eval_freq(&hp));
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("recordings/{}-{}-seed{}", a.env, a.algo, a.seed)));
    let auto = a.resume.as_deref() == Some(Path::new("auto"));
    let resume = if auto {
        match auto_resume(&out)? {
            AutoResume::Finished(f) => {
                println!(
                    "{}: already finished at step {} of {} (finished.json); nothing to train",
                    out.display(),
                    f.step,
                    f.target_steps
                );
                return Ok(());
            }
            AutoResume::Continue(ckpt) => Some(ckpt),
            AutoResume::Fresh => None,
        }
    } else {
        a.resume.clone()
    };
    // With a sidecar, --steps (when given) is the run's total; `auto` always takes it so.
    let exact = resume.as_deref().is_some_and(|r| sidecar_path(r).exists());
    let total_steps = (auto || (exact && steps_given)).then_some(steps as u64);
    if !(a.replay_save_limit_gib.is_finite() && a.replay_save_limit_gib > 0.0) {
        anyhow::bail!("--replay-save-limit-gib must be a positive number of GiB");
    }
    let state = StateOptions {
        every_checkpoint: a.save_replay_buffer,
        on_stop: a.save_replay_buffer || auto,
        max_bytes: (a.replay_save_limit_gib * (1u64 << 30) as f64) as u64,
        total_steps,
    };
    let stop = Arc::new(AtomicBool::new(false));
    // SIGTERM / SIGUSR1: stop after the current step, save (with the state), exit 75.
    let interrupted = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGUSR1] {
        signal_hook::flag::register(signal, stop.clone()).context("installing a signal handler")?;
        signal_hook::flag::register(signal, interrupted.clone()).context("installing a signal handler")?;
    }
    {
        let stop = stop.clone();
        // First Ctrl-C: finish the step, save, exit. Second: exit now.
        let _ = ctrlc::set_handler(move || {
            if stop.swap(true, Ordering::SeqCst) {
                std::process::exit(130);
            }
            eprintln!("\nstopping: writing the final checkpoint (Ctrl-C again to abort)");
        });
    }
    let opts = TrainOptions {
        env_id: a.env.clone(),
        algo: a.algo,
        steps,
        seed: a.seed,
        out_dir: out.clone(),
        hyperparams: hp,
        proto,
        device: parse_device(&a.device)?,
        checkpoint_every: a.checkpoint_every,
        eval_freq,
        eval_episodes: a.eval_episodes,
        resume,
        stop,
        record: RecordSpec {
            formats: RecordSpec::parse_formats(&a.record)?,
            every_updates: a.record_every,
            flush_interval: Duration::try_from_secs_f64(a.record_flush_secs)
                .ok()
                .filter(|d| !d.is_zero())
                .context("--record-flush-secs must be a positive number of seconds")?,
        },
        state,
    };
    let bar = ProgressBar::new(steps as u64);
    bar.set_style(
        ProgressStyle::with_template("{spinner} [{bar:30}] {pos}/{len} steps  {per_sec}  ETA {eta}  {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let mut cb = Bar(bar);
    let summary = train(&opts, &mut cb)?;
    cb.0.finish_and_clear();
    println!(
        "trained {} steps, {} episodes in {:.1} s ({:.0} env steps/s of training); checkpoint {}",
        summary.steps,
        summary.episodes,
        summary.run_seconds,
        summary.steps_per_second,
        summary.checkpoint.display()
    );
    if summary.evaluations > 0 {
        println!(
            "{} evaluations took {:.1} s ({:.1}% of the run)",
            summary.evaluations,
            summary.eval_seconds,
            summary.eval_percent()
        );
    }
    if let Some(e) = summary.eval {
        println!(
            "eval: {:.2} ± {:.2} over {} deterministic episodes (the final model, agent.safetensors)",
            e.mean,
            e.std,
            e.returns.len()
        );
    }
    if let Some(b) = summary.best {
        println!("best evaluation: step {}, {:.2} ± {:.2} (best.safetensors)", b.step, b.mean, b.std);
    }
    if !summary.recordings.is_empty() {
        println!(
            "recorded {} (Foxglove opens .mcap; `rerun FILE.rrd` with rerun-sdk 0.36.3)",
            summary.recordings.join(", ")
        );
    }
    if summary.stopped_early && interrupted.load(Ordering::SeqCst) {
        let how = if opts.state.on_stop { "--resume auto (or the same command)" } else { "--resume" };
        println!(
            "interrupted at step {}: checkpoint {} written; continue with {how} (exit {EXIT_INTERRUPTED})",
            summary.steps,
            summary.checkpoint.display()
        );
        std::process::exit(EXIT_INTERRUPTED);
    }
    if summary.stopped_early {
        println!(
            "stopped early at step {}; resume with --resume {}",
            summary.steps,
            summary.checkpoint.display()
        );
    }
    Ok(())
}
