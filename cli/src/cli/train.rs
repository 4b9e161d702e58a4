//! `protosac train`: trains an agent into `--out`, with a progress bar (steps/s, last episode
//! return, ETA) and a final deterministic evaluation. Ctrl-C stops after the current step and
//! still writes the final checkpoint.

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use inspector_core::checkpoint::{Algo, Evaluation};
use inspector_core::device::parse_device;
use inspector_core::hyperparams::default_eval_freq;
use inspector_core::hyperparams::{apply_overrides, ProtoHyperparams, SacHyperparams};
use inspector_core::record::RecordSpec;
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
    /// Continue from a checkpoint (networks, α and counters; not the replay buffer).
    #[arg(long)]
    pub resume: Option<PathBuf>,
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

impl TrainCallback for Bar {
    fn on_start(&mut self, o: &TrainOptions) {
        let resumed = o.resume.as_ref().map(|r| format!(", resuming {}", r.display())).unwrap_or_default();
        self.0.println(format!(
            "training {} on {} for {} steps (seed {}{resumed}) into {}",
            o.algo,
            o.env_id,
            o.steps,
            o.seed,
            o.out_dir.display()
        ));
    }
    fn on_step(&mut self, p: &TrainProgress) {
        // Redrawing costs microseconds; every 32 steps keeps it off the hot path.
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
        self.0.println(format!("step {step}: {n} prototypes {what} (prototype_events.jsonl)"));
    }
    fn on_evaluation(&mut self, e: &Evaluation) {
        self.0.println(format!(
            "step {}: eval {:.2} ± {:.2} over {} episodes (evaluations.csv)",
            e.step, e.mean, e.std, e.episodes
        ));
    }
    fn on_eval_start(&mut self, episodes: usize) {
        self.0.finish_and_clear();
        eprintln!("evaluating {episodes} deterministic episodes…");
    }
}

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
    let steps = super::args::Steps::resolve(a.steps, &a.env, hp.n_timesteps)?;
    let eval_freq = a.eval_freq.unwrap_or(default_eval_freq(&hp));
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("recordings/{}-{}-seed{}", a.env, a.algo, a.seed)));
    let stop = Arc::new(AtomicBool::new(false));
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
        resume: a.resume.clone(),
        stop,
        record: RecordSpec {
            formats: RecordSpec::parse_formats(&a.record)?,
            every_updates: a.record_every,
            flush_interval: Duration::try_from_secs_f64(a.record_flush_secs)
                .ok()
                .filter(|d| !d.is_zero())
                .context("--record-flush-secs must be a positive number of seconds")?,
        },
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
    if summary.stopped_early {
        println!(
            "stopped early at step {}; resume with --resume {}",
            summary.steps,
            summary.checkpoint.display()
        );
    }
    Ok(())
}
