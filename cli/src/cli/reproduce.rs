//! `protosac reproduce`: trains ProtoSAC and SAC for each seed with the per-env defaults (the
//! paper's Table 4 hyperparameters, as `protosac train` uses them) and writes the report with
//! the paper's Table 2/3 numbers beside ours. Training is `inspector_core::train::train`, as in
//! `protosac train` and `bench learn`; the report is `protosac report`'s.

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use inspector_core::checkpoint;
use inspector_core::device::parse_device;
use inspector_core::explain::report::{paper, ModelSource, ReportOptions};
use inspector_core::hyperparams::{ProtoHyperparams, SacHyperparams};
use inspector_core::record::RecordSpec;
use inspector_core::train::{train, TrainCallback, TrainOptions, TrainProgress};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

#[derive(clap::Args)]
pub struct ReproduceArgs {
    #[arg(long)]
    pub env: String,
    #[arg(long, value_delimiter = ',', default_value = "0,1,2")]
    pub seeds: Vec<u64>,
    /// Env steps per run: a number, or `paper` for Table 4's timesteps (default: the env's
    /// `n_timesteps`, as `protosac train`).
    #[arg(long)]
    pub steps: Option<String>,
    /// Algorithms to train (default both).
    #[arg(long, value_delimiter = ',', default_value = "protosac,sac")]
    pub algos: Vec<String>,
    /// Runs go to OUT/<env>-<algo>-seed<seed>/, the report to OUT/report/
    /// (default: recordings/reproduce-<env>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Override one hyperparameter of every run, as `train --hp` (repeatable).
    #[arg(long = "hp", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Train again even when a run's checkpoint already has the requested steps and settings.
    #[arg(long)]
    pub retrain: bool,
    /// Report: deterministic episodes of the evaluation and fidelity (the paper uses 30).
    #[arg(long, default_value_t = 30)]
    pub episodes: usize,
    /// Report: episodes per k of the pruning sweep (default: --episodes, at most 100).
    #[arg(long)]
    pub pruning_episodes: Option<usize>,
    /// Report: seed of the evaluation episodes (episode i uses seed S + i).
    #[arg(long, default_value_t = 0)]
    pub eval_seed: u64,
    #[arg(long, default_value_t = 4)]
    pub top: usize,
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Which model of each run the report evaluates: `final` (agent.safetensors, the model
    /// training ended with) or `best` (best.safetensors, its best evaluation during training).
    /// The report says which one each row is.
    #[arg(long, default_value = "final", value_parser = ["final", "best"])]
    pub model: String,
    /// Recordings of each run, as `train --record`.
    #[arg(long, default_value = "mcap,rrd")]
    pub record: String,
}

struct Bar(ProgressBar);

impl TrainCallback for Bar {
    fn on_step(&mut self, p: &TrainProgress) {
        if p.run_steps.is_multiple_of(32) {
            self.0.set_position(p.run_steps);
        }
    }
    fn on_episode(&mut self, p: &TrainProgress, ret: f64, _len: usize) {
        self.0.set_message(format!("ep {} return {ret:.1}", p.episodes));
    }
}

/// Whether `path` already holds the run these options would train.
fn already_trained(path: &Path, opts: &TrainOptions) -> bool {
    let Ok(c) = checkpoint::read_config(path) else { return false };
    let same_hp = {
        let mut hp = c.hyperparams.clone();
        hp.n_timesteps = opts.hyperparams.n_timesteps;
        hp == opts.hyperparams
    };
    let same_proto = opts.algo != "protosac" || c.protosac.as_ref() == Some(&opts.proto);
    c.algo == opts.algo
        && c.env_id == opts.env_id
        && c.seed == opts.seed
        && c.step == opts.steps as u64
        && same_hp
        && same_proto
}

fn steps_for(arg: Option<&str>, env: &str, hp: &SacHyperparams) -> Result<usize> {
    Ok(match arg {
        None => hp.n_timesteps,
        Some("paper") => paper::timesteps(env)
            .with_context(|| format!("--steps paper: the paper's Table 4 has no timesteps for {env}"))?,
        Some(n) => n.parse().with_context(|| format!("--steps `{n}`: expected a number or `paper`"))?,
    })
}

pub fn run(a: ReproduceArgs) -> Result<()> {
    anyhow::ensure!(!a.seeds.is_empty(), "--seeds is empty");
    for algo in &a.algos {
        anyhow::ensure!(
            algo == "sac" || algo == "protosac",
            "--algos: unknown algo `{algo}` (sac, protosac)"
        );
    }
    let device = parse_device(&a.device)?;
    let out = a.out.clone().unwrap_or_else(|| PathBuf::from(format!("recordings/reproduce-{}", a.env)));
    let report_opts = ReportOptions {
        episodes: a.episodes,
        pruning_episodes: Some(super::report::pruning_episodes(a.pruning_episodes, a.episodes)),
        seed: a.eval_seed,
        top: a.top,
        title: format!("Reproducing ProtoSAC on {}", a.env),
    };
    report_opts.validate()?; // before hours of training
    let record = RecordSpec { formats: RecordSpec::parse_formats(&a.record)?, ..RecordSpec::default() };
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        let _ = ctrlc::set_handler(move || {
            if stop.swap(true, Ordering::SeqCst) {
                std::process::exit(130);
            }
            eprintln!("\nstopping: writing the current run's checkpoint (Ctrl-C again to abort)");
        });
    }

    let mut runs: Vec<(String, TrainOptions)> = Vec::new();
    for &seed in &a.seeds {
        // ProtoSAC first, as the paper's tables list it beside SAC.
        for algo in &a.algos {
            let (hp, proto): (SacHyperparams, ProtoHyperparams) =
                super::train::hyperparams(&a.env, algo, None, &a.overrides)?;
            let steps = steps_for(a.steps.as_deref(), &a.env, &hp)?;
            let eval_freq = inspector_core::hyperparams::default_eval_freq(&hp);
            let name = format!("{}-{algo}-seed{seed}", a.env);
            runs.push((
                name.clone(),
                TrainOptions {
                    env_id: a.env.clone(),
                    algo: algo.clone(),
                    steps,
                    seed,
                    out_dir: out.join(&name),
                    hyperparams: hp,
                    proto,
                    device,
                    checkpoint_every: 0,
                    // As `protosac train`: evaluations.csv and best.safetensors in every run.
                    eval_freq,
                    eval_episodes: a.episodes,
                    resume: None,
                    stop: stop.clone(),
                    record: record.clone(),
                },
            ));
        }
    }
    if let Some(t) = paper::timesteps(&a.env) {
        if runs.iter().any(|(_, o)| o.steps < t) {
            eprintln!("note: the paper trains {t} steps on {} (Table 4; `--steps paper`)", a.env);
        }
    }

    let mut sources = Vec::new();
    for (k, (name, opts)) in runs.iter().enumerate() {
        let ckpt = opts.out_dir.join("agent.safetensors");
        if !a.retrain && already_trained(&ckpt, opts) {
            eprintln!(
                "[{}/{}] {name}: already trained ({} steps), reusing {}",
                k + 1,
                runs.len(),
                opts.steps,
                ckpt.display()
            );
        } else {
            let bar = ProgressBar::new(opts.steps as u64);
            bar.set_style(
                ProgressStyle::with_template(
                    "{spinner} {prefix} [{bar:30}] {pos}/{len} steps  {per_sec}  ETA {eta}  {msg}",
                )
                .expect("valid template")
                .progress_chars("=> "),
            );
            bar.set_prefix(format!("[{}/{}] {name}", k + 1, runs.len()));
            bar.enable_steady_tick(Duration::from_millis(200));
            let mut cb = Bar(bar);
            let s = train(opts, &mut cb)?;
            cb.0.finish_and_clear();
            anyhow::ensure!(
                !s.stopped_early,
                "stopped at step {} of {name}; run the same command again to retrain it and report",
                s.steps
            );
            eprintln!(
                "[{}/{}] {name}: trained {} steps in {:.1} s ({:.0} env steps/s)",
                k + 1,
                runs.len(),
                s.steps,
                s.run_seconds,
                s.steps_per_second
            );
        }
        let path = match a.model.as_str() {
            "best" => {
                let best = opts.out_dir.join("best.safetensors");
                anyhow::ensure!(
                    best.is_file(),
                    "{}: no best.safetensors (trained before evaluation during training existed?); --retrain",
                    opts.out_dir.display()
                );
                best
            }
            _ => ckpt,
        };
        let id = if a.model == "best" { format!("{name}:best") } else { name.clone() };
        sources.push(ModelSource { id, path });
    }
    super::report::make(&sources, &[], &report_opts, &out.join("report")).map(|_| ())
}
