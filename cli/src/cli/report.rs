//! `protosac report`: batch fidelity reports (report.html, report.json, report.md) over one or
//! more checkpoints and `protosac sweep` directories (their learning curves, cells and final
//! models). Thin: collects the checkpoints, shows progress bars and calls
//! `inspector_core::explain::report`, which computes everything with the same functions as the
//! server.

use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use inspector_core::explain::report::{
    self, ModelReport, ModelSource, Report, ReportOptions, ReportProgress, SweepData,
};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

#[derive(clap::Args)]
pub struct ReportArgs {
    /// A checkpoint (.safetensors); repeatable.
    #[arg(long = "model")]
    pub model: Vec<PathBuf>,
    /// A directory of checkpoints: every *.safetensors below it except in `checkpoints/`
    /// folders; repeatable.
    #[arg(long = "models")]
    pub models: Vec<PathBuf>,
    /// A `protosac sweep` directory (its sweep.json): the learning curves of its done cells
    /// (Figures 2, 6, 7), every cell's status, and its done cells' final models in the tables,
    /// grouped by env, algo and variant; repeatable, and combines with --model / --models.
    #[arg(long = "sweep")]
    pub sweep: Vec<PathBuf>,
    /// Deterministic episodes of the evaluation and the fidelity metrics (≤ 200).
    #[arg(long, default_value_t = 30)]
    pub episodes: usize,
    /// Episodes per k of the pruning sweep (≤ 100; default: --episodes, at most 100).
    #[arg(long)]
    pub pruning_episodes: Option<usize>,
    /// Leave out the pruning sweep (the slowest part).
    #[arg(long)]
    pub no_pruning: bool,
    /// Episode i is reset with seed S + i.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Prototypes shown with source state and Gaussian, by τ descending.
    #[arg(long, default_value_t = 4)]
    pub top: usize,
    /// Output directory (report.html, report.json, report.md, assets/).
    #[arg(long, default_value = "recordings/report")]
    pub out: PathBuf,
    #[arg(long, default_value = "ProtoSAC Inspector fidelity report")]
    pub title: String,
}

/// One progress bar per step of each model; a summary line per model.
struct Bars {
    bar: Mutex<Option<ProgressBar>>,
}

impl ReportProgress for Bars {
    fn begin(&self, model: &str, k: usize, n: usize, step: &str, total: usize) {
        let bar = if total > 1 {
            ProgressBar::new(total as u64).with_style(
                ProgressStyle::with_template(
                    "{spinner} {prefix} [{bar:30}] {pos}/{len}  {elapsed}  ETA {eta}",
                )
                .expect("valid template")
                .progress_chars("=> "),
            )
        } else {
            ProgressBar::new_spinner().with_style(
                ProgressStyle::with_template("{spinner} {prefix}  {elapsed}").expect("valid template"),
            )
        };
        bar.set_prefix(format!("[{k}/{n}] {model}: {step}"));
        bar.enable_steady_tick(Duration::from_millis(120));
        *self.bar.lock().expect("bar lock") = Some(bar);
    }
    fn advance(&self, done: usize, _total: usize) {
        if let Some(b) = &*self.bar.lock().expect("bar lock") {
            b.set_position(done as u64);
        }
    }
    fn end(&self) {
        if let Some(b) = self.bar.lock().expect("bar lock").take() {
            b.finish_and_clear();
        }
    }
    fn model_done(&self, m: &ModelReport) {
        eprintln!("{}", summary(m));
    }
}

fn summary(m: &ModelReport) -> String {
    let mut s = format!(
        "{} ({} {}, seed {}, step {}): return {:.2} ± {:.2}",
        m.id, m.env, m.algo, m.seed, m.step, m.evaluation.mean, m.evaluation.std
    );
    if let Some(p) = &m.protosac {
        s += &format!(", fidelity {:.4} ± {:.4}", p.fidelity.fidelity.mean, p.fidelity.fidelity.std);
        if let Some(k) = p.pruning.as_ref().and_then(|sw| sw.smallest_kept_95) {
            s += &format!(", 95% of the return with {k} of {} prototypes", m.n_prototypes);
        }
    }
    s + &format!(" ({:.1} s)", m.timing.total_s)
}

/// `--pruning-episodes`, else `--episodes` capped at the sweep's limit.
pub fn pruning_episodes(given: Option<usize>, episodes: usize) -> usize {
    given.unwrap_or(episodes.min(inspector_core::explain::pruning::MAX_EPISODES))
}

/// Builds and writes a report; prints where it went and how long it took. Shared with
/// `protosac reproduce`.
pub fn make(
    sources: &[ModelSource],
    optional: &[ModelSource],
    opts: &ReportOptions,
    out: &Path,
) -> Result<Report> {
    make_with_sweeps(sources, optional, &SweepData::default(), opts, out)
}

/// [`make`] with the models, curves and cells of sweep directories.
fn make_with_sweeps(
    sources: &[ModelSource],
    optional: &[ModelSource],
    sweeps: &SweepData,
    opts: &ReportOptions,
    out: &Path,
) -> Result<Report> {
    let t = Instant::now();
    let r = report::build_all(sources, optional, sweeps, opts, &Bars { bar: Mutex::new(None) })?;
    for s in &r.skipped {
        eprintln!("warning: skipped {}: {}", s.path, s.error);
    }
    let w = report::write(&r, out)?;
    println!(
        "report on {} model(s) in {:.2} s: {} ({} and {} beside it)",
        r.models.len(),
        t.elapsed().as_secs_f64(),
        w.html.display(),
        w.json.file_name().unwrap_or_default().to_string_lossy(),
        w.markdown.file_name().unwrap_or_default().to_string_lossy()
    );
    Ok(r)
}

pub fn run(a: ReportArgs) -> Result<()> {
    anyhow::ensure!(
        !a.model.is_empty() || !a.models.is_empty() || !a.sweep.is_empty(),
        "name at least one checkpoint with --model FILE, a directory with --models DIR or a sweep with --sweep DIR"
    );
    for dir in &a.sweep {
        report::check_sweep_dir(dir)?;
    }
    let mut sweeps = report::read_sweeps(&a.sweep)?;
    for s in &sweeps.sweeps {
        eprintln!("sweep {}", report_cells(s));
    }
    let mut named: Vec<ModelSource> =
        a.model.iter().map(|p| ModelSource { id: report::model_id(p, None), path: p.clone() }).collect();
    let mut found = Vec::new();
    for dir in &a.models {
        let files = report::discover(dir)?;
        anyhow::ensure!(!files.is_empty(), "no *.safetensors under {}", dir.display());
        found.extend(files.into_iter().map(|p| ModelSource { id: report::model_id(&p, Some(dir)), path: p }));
    }
    // Unique ids over the three lists, in order.
    let (n_named, n_swept) = (named.len(), sweeps.models.len());
    named.extend(sweeps.models.iter().map(|m| m.source.clone()));
    named.append(&mut found);
    report::dedup_ids(&mut named);
    let found = named.split_off(n_named + n_swept);
    for (m, source) in sweeps.models.iter_mut().zip(named.split_off(n_named)) {
        m.source = source;
    }
    let opts = ReportOptions {
        episodes: a.episodes,
        pruning_episodes: (!a.no_pruning).then(|| pruning_episodes(a.pruning_episodes, a.episodes)),
        seed: a.seed,
        top: a.top,
        title: a.title,
    };
    make_with_sweeps(&named, &found, &sweeps, &opts, &a.out).map(|_| ())
}

/// A sweep's line on stderr: its cells by status, and each cell not done by name.
fn report_cells(s: &report::SweepReport) -> String {
    use inspector_core::explain::sweep::CellStatus;
    let mut line = format!("{}: {}", s.dir, s.counts());
    for c in s.cells.iter().filter(|c| c.status != CellStatus::Done) {
        line += &format!("\n  {} is {}: not in the report's tables or curves", c.name, c.status.as_str());
    }
    line
}
