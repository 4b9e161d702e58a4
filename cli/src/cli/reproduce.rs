//! `protosac reproduce`: the paper's comparison as one command. For each seed it trains ProtoSAC
//! and SAC with the per-env defaults (as `protosac train` uses them; docs/protosac.md says
//! where they differ from Table 4), distils a Shared-PW-Net (eq. 9) from that seed's SAC, and
//! writes the report: Tables 2 and 3 with all three methods and Table 5 (training times from
//! the runs' own `config.train_seconds`), each beside the paper's numbers. Training is
//! `inspector_core::train::train`, as in `protosac train` and `protosac-bench learn`; distillation is
//! `protosac distill`'s; the report is `protosac report`'s.

use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use inspector_core::checkpoint::{self, Algo};
use inspector_core::device::parse_device;
use inspector_core::explain::report::{paper, ModelSource, ReportOptions};
use inspector_core::hyperparams::{ProtoHyperparams, SacHyperparams};
use inspector_core::record::RecordSpec;
use inspector_core::train::distill::{distill, DistillHyperparams, DistillOptions, PredictionLayer};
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
    pub steps: Option<super::args::Steps>,
    /// Methods (default all three). `shared_pw_net` is distilled from the same seed's SAC
    /// run, so it needs `sac` too (or a SAC run already in OUT).
    #[arg(long, value_delimiter = ',', default_value = "protosac,sac,shared_pw_net")]
    pub algos: Vec<Algo>,
    /// A Shared-PW-Net distillation setting, as `distill --hp` (repeatable).
    #[arg(long = "distill-hp", value_name = "KEY=VALUE")]
    pub distill_overrides: Vec<String>,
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
    let same_proto = opts.algo != Algo::ProtoSac || c.protosac.as_ref() == Some(&opts.proto);
    c.algo == opts.algo
        && c.env_id == opts.env_id
        && c.seed == opts.seed
        && c.step == opts.steps as u64
        && same_hp
        && same_proto
}

pub fn run(a: ReproduceArgs) -> Result<()> {
    anyhow::ensure!(!a.seeds.is_empty(), "--seeds is empty");
    for algo in &a.algos {
        anyhow::ensure!(
            matches!(algo, Algo::Sac | Algo::ProtoSac | Algo::SharedPwNet),
            "--algos: `{algo}` is not one of the paper's methods (sac, protosac, shared_pw_net)"
        );
    }
    let distill_hp = paper_distill_hyperparams(&a.distill_overrides)?;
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
        // ProtoSAC first, as the paper's tables list it beside SAC; Shared-PW-Net after them.
        for &algo in a.algos.iter().filter(|a| **a != Algo::SharedPwNet) {
            let (hp, proto): (SacHyperparams, ProtoHyperparams) =
                super::train::hyperparams(&a.env, algo, None, &a.overrides)?;
            let steps = super::args::Steps::resolve(a.steps, &a.env, hp.n_timesteps)?;
            let eval_freq = inspector_core::hyperparams::default_eval_freq(&hp);
            let name = format!("{}-{algo}-seed{seed}", a.env);
            runs.push((
                name.clone(),
                TrainOptions {
                    env_id: a.env.clone(),
                    algo,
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
                    state: Default::default(),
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
    // Seeds whose SAC this call trained: their Shared-PW-Net is distilled again.
    let mut retrained_sac: Vec<u64> = Vec::new();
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
            if opts.algo == Algo::Sac {
                retrained_sac.push(opts.seed);
            }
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

    // Shared-PW-Net: distilled from each seed's SAC model (the one the report evaluates).
    if a.algos.contains(&Algo::SharedPwNet) {
        for &seed in &a.seeds {
            if stop.load(Ordering::SeqCst) {
                anyhow::bail!("stopped before distilling; run the same command again to go on");
            }
            let sac_name = format!("{}-sac-seed{seed}", a.env);
            let teacher =
                match sources.iter().find(|s| s.id == sac_name || s.id == format!("{sac_name}:best")) {
                    Some(s) => s.path.clone(),
                    None => {
                        let file = if a.model == "best" { "best.safetensors" } else { "agent.safetensors" };
                        out.join(&sac_name).join(file)
                    }
                };
            anyhow::ensure!(
                teacher.is_file(),
                "shared_pw_net seed {seed}: no SAC model at {} to distil (add `sac` to --algos)",
                teacher.display()
            );
            let name = format!("{}-shared_pw_net-seed{seed}", a.env);
            let dir = out.join(&name);
            let ckpt = dir.join("agent.safetensors");
            let fresh_teacher = retrained_sac.contains(&seed);
            if !a.retrain && !fresh_teacher && already_distilled(&ckpt, &teacher, seed, &distill_hp) {
                eprintln!("{name}: already distilled from {}, reusing {}", teacher.display(), ckpt.display());
            } else {
                let bar = ProgressBar::new((distill_hp.epochs + distill_hp.head_epochs) as u64);
                bar.set_style(
                    ProgressStyle::with_template(
                        "{spinner} {prefix} [{bar:30}] {pos}/{len} epochs  ETA {eta}  {msg}",
                    )
                    .expect("valid template")
                    .progress_chars("=> "),
                );
                bar.set_prefix(format!("{name} (from {sac_name})"));
                let opts = DistillOptions {
                    teacher: teacher.clone(),
                    out_dir: dir.clone(),
                    seed,
                    hyperparams: distill_hp.clone(),
                    device,
                };
                let summary = distill(&opts, &mut |e| {
                    bar.inc(1);
                    bar.set_message(format!("{} mse {:.4}", e.stage, e.train_mse));
                })?;
                bar.finish_and_clear();
                eprintln!(
                    "{name}: distilled in {:.1} s, imitation MSE {:.5} (train), {} distinct prototypes",
                    summary.seconds, summary.info.train_mse, summary.info.distinct_prototypes
                );
            }
            sources.push(ModelSource { id: name, path: ckpt });
        }
    }
    super::report::make(&sources, &[], &report_opts, &out.join("report")).map(|_| ())
}

/// The paper's Shared-PW-Net distillation settings with `--distill-hp` overrides, as
/// `protosac distill --hp` applies them to its defaults: `reproduce` and `sweep` (whose cells
/// run `protosac distill --hp …`) compare against eq. 9's linear head, so a mixture is refused.
pub fn paper_distill_hyperparams(overrides: &[String]) -> Result<DistillHyperparams> {
    let mut hp = DistillHyperparams::default();
    hp.apply_overrides(overrides)?;
    hp.validate()?;
    anyhow::ensure!(
        hp.prediction_layer == PredictionLayer::Linear,
        "--distill-hp prediction_layer: the paper's Shared-PW-Net is eq. 9's `linear` head; distil a \
         mixture with `protosac distill --prediction-layer mixture`"
    );
    Ok(hp)
}

/// Whether `path` already holds the Shared-PW-Net these settings would distil from `teacher`
/// (the same teacher file at the same step, updates, seed and hyperparameters, and the same
/// distillation settings). A teacher this call trained is always distilled again.
fn already_distilled(path: &Path, teacher: &Path, seed: u64, hp: &DistillHyperparams) -> bool {
    let (Ok(c), Ok(t)) = (checkpoint::read_config(path), checkpoint::read_config(teacher)) else {
        return false;
    };
    let Some(d) = c.distill else { return false };
    c.algo == Algo::SharedPwNet
        && c.seed == seed
        && Path::new(&d.teacher) == teacher
        && d.teacher_step == t.step
        && d.teacher_seed == t.seed
        && c.hyperparams == t.hyperparams
        && c.step == t.step + d.collected_states as u64
        && &d.hyperparams == hp
}
