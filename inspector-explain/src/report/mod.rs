//! Batch fidelity reports (`protosac report`, `protosac reproduce`): for each checkpoint its
//! evaluation return and, for ProtoSAC, the fidelity metrics, the pruning sweep, the top-τ
//! prototypes with their source states and Gaussians, τ and drift; across checkpoints one
//! comparison table grouped by env and algo (the paper's Tables 2–3) with the paper's values
//! beside ours. Written as `report.json` (every number), `report.md` and a self-contained
//! `report.html`.
//!
//! Nothing here computes a metric of its own: the numbers come from [`crate::evaluate`],
//! [`crate::fidelity`], [`crate::pruning`] and [`crate::gallery`], the figures from
//! [`crate::plots`], exactly as the server serves them. This module gathers, aggregates across
//! seeds ([`compare`]) and writes ([`html`], [`markdown`]).
//!
//! What each number means: `docs/report.md`.

pub mod compare;
pub mod html;
pub mod markdown;
pub mod paper;

use crate::breakdown::HeadKind;
use crate::config::Algo;
use crate::error::{ExplainError, Result};
use crate::evaluate::{evaluate, EvalResult};
use crate::fidelity::{fidelity, FidelityReport, MeanStd, MAX_EPISODES as MAX_FIDELITY_EPISODES};
use crate::gallery::{gallery, state_png, PrototypeCard};
use crate::model::{Distribution, Head, Model};
use crate::plots::{self, LineChart, Series};
use crate::pruning::{pruning_sweep, PruningSweep, MAX_EPISODES as MAX_PRUNING_EPISODES};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

pub use compare::ComparisonRow;

/// The `format` field of report.json.
pub const FORMAT: &str = "protosac-report/1";

/// A checkpoint to report on and the id it is shown under.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ModelSource {
    pub id: String,
    pub path: PathBuf,
}

/// What to compute.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReportOptions {
    /// Episodes of the evaluation and of the fidelity metrics.
    pub episodes: usize,
    /// Episodes per k of the pruning sweep (`None`: no sweep).
    pub pruning_episodes: Option<usize>,
    /// Episode i is reset with seed `seed + i` (as everywhere: [`crate::evaluate`]).
    pub seed: u64,
    /// Prototypes shown with image and Gaussian, by τ descending.
    pub top: usize,
    pub title: String,
}

impl ReportOptions {
    /// Checks the options against the limits of the functions they are passed to.
    pub fn validate(&self) -> Result<()> {
        if self.episodes == 0 || self.episodes > MAX_FIDELITY_EPISODES {
            return Err(ExplainError::invalid(format!(
                "episodes must be between 1 and {MAX_FIDELITY_EPISODES} (the fidelity limit), got {}",
                self.episodes
            )));
        }
        if let Some(e) = self.pruning_episodes {
            if e == 0 || e > MAX_PRUNING_EPISODES {
                return Err(ExplainError::invalid(format!(
                    "pruning episodes must be between 1 and {MAX_PRUNING_EPISODES}, got {e}"
                )));
            }
        }
        Ok(())
    }
}

/// How long each part took, in seconds (the only numbers of a report that vary between runs).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    pub load_s: f64,
    pub evaluation_s: f64,
    pub fidelity_s: f64,
    pub pruning_s: f64,
    pub figures_s: f64,
    pub total_s: f64,
}

/// The prototypes' importance ([`crate::model::ProtoNet::importance`]): τ for ProtoSAC,
/// ‖W_{·i}‖₂ for Shared-PW-Net.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ImportanceSummary {
    /// What the values are: `tau` (eq. 10) or `prediction_weight_norm` (eq. 9's columns).
    pub of: String,
    /// By prototype index.
    pub values: Vec<f32>,
    pub min: f64,
    pub max: f64,
    pub mean: f64,
    pub sum: f64,
    /// Share of the sum held by the `top` largest.
    pub top_share: f64,
    /// (Σ v)² / Σ v²: N when all are equal, 1 when one prototype holds all of it.
    pub effective_number: f64,
}

impl ImportanceSummary {
    /// The symbol reports print for it.
    pub fn symbol(&self) -> &'static str {
        if self.of == "tau" {
            "τ"
        } else {
            "‖W·i‖₂"
        }
    }

    pub fn of(of: &str, tau: &[f32], top: usize) -> Self {
        let v: Vec<f64> = tau.iter().map(|&t| t as f64).collect();
        let sum: f64 = v.iter().sum();
        let sq: f64 = v.iter().map(|t| t * t).sum();
        let mut sorted = v.clone();
        sorted.sort_by(|a, b| b.total_cmp(a));
        let top_sum: f64 = sorted.iter().take(top).sum();
        Self {
            of: of.to_string(),
            values: tau.to_vec(),
            min: v.iter().cloned().fold(f64::INFINITY, f64::min),
            max: v.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
            mean: sum / v.len().max(1) as f64,
            sum,
            top_share: if sum > 0.0 { top_sum / sum } else { f64::NAN },
            effective_number: if sq > 0.0 { sum * sum / sq } else { f64::NAN },
        }
    }
}

/// A prototype card's facts as (label, value) pairs for the reports, in the model's own terms:
/// τ, μ, σ and action mode for the mixture (σ marked as not sampled under gSDE), ‖W·i‖₂ and
/// W's column for the linear layer; then drift and source step for both.
pub fn card_facts(p: &ProtoSection, c: &PrototypeCard) -> Vec<(&'static str, String)> {
    let v = |x: &Option<Vec<f32>>| x.as_deref().map(|v| vec_text(v, 3)).unwrap_or_else(|| "—".into());
    let mut out = match p.head {
        HeadKind::Mixture => vec![
            ("τ", format!("{:.4}", c.importance)),
            ("μ", v(&c.mu)),
            (
                "σ",
                if p.distribution == Distribution::Gsde {
                    "not sampled (gSDE: the noise comes from the latent z)".into()
                } else {
                    v(&c.sigma)
                },
            ),
            ("action mode", v(&c.action_mode)),
        ],
        HeadKind::Linear => {
            vec![("‖W·i‖₂", format!("{:.4}", c.importance)), ("W·i (eq. 9)", v(&c.prediction_weight))]
        }
    };
    out.push(("drift", c.drift.map(|d| format!("{d:.4}")).unwrap_or_else(|| "—".into())));
    out.push(("source step", c.source_step.map(|s| s.to_string()).unwrap_or_else(|| "—".into())));
    out
}

/// `[a, b, …]` with `d` decimals.
pub fn vec_text(v: &[f32], d: usize) -> String {
    let parts: Vec<String> = v.iter().map(|x| format!("{x:.d$}")).collect();
    format!("[{}]", parts.join(", "))
}

/// Drift ‖p_i − f_s(nearest real state)‖₂ over the prototypes that record it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DriftSummary {
    pub n: usize,
    pub mean: f64,
    pub std: f64,
    pub max: f64,
}

impl DriftSummary {
    pub fn of(cards: &[PrototypeCard]) -> Option<Self> {
        let d: Vec<f64> = cards.iter().filter_map(|c| c.drift).map(|d| d as f64).collect();
        if d.is_empty() {
            return None;
        }
        let MeanStd { mean, std } = MeanStd::of(&d);
        Some(Self { n: d.len(), mean, std, max: d.iter().cloned().fold(f64::NEG_INFINITY, f64::max) })
    }
}

/// The ProtoSAC part of a model's report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProtoSection {
    /// [`crate::fidelity::fidelity`] over `episodes` episodes from `seed`, as the server's
    /// `GET /api/models/{id}/fidelity` returns it.
    pub fidelity: FidelityReport,
    /// [`crate::pruning::pruning_sweep`] over k = 0 … N−1, as the server's pruning job returns it.
    pub pruning: Option<PruningSweep>,
    /// The prediction layer: eq. 10–11's mixture or eq. 9's linear layer.
    pub head: HeadKind,
    /// How the model's stochastic policy samples (the per-prototype σ_i only under `gaussian`).
    pub distribution: Distribution,
    pub importance: ImportanceSummary,
    pub drift: Option<DriftSummary>,
    /// The indices of the `top` prototypes by importance, descending.
    pub top: Vec<usize>,
    /// Every prototype by importance descending (index on ties), as `GET /api/models/{id}/prototypes`.
    pub prototypes: Vec<PrototypeCard>,
}

/// Rendered figures of one model (not part of report.json).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Figures {
    pub tau_svg: Option<String>,
    pub curves_svg: Option<String>,
    pub pruning_svg: Option<String>,
    pub drift_svg: Option<String>,
    /// Per top prototype: its index, the PNG of its source state (when the checkpoint has one)
    /// and its Gaussian plot.
    pub prototypes: Vec<PrototypeFigure>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct PrototypeFigure {
    pub index: usize,
    pub state_png: Option<Vec<u8>>,
    /// [`plots::gaussian_svg`], as the server's `gaussian.svg` (none without per-prototype
    /// Gaussians that the agent samples from).
    pub gaussian_svg: Option<String>,
}

/// One checkpoint's report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelReport {
    pub id: String,
    pub path: String,
    pub env: String,
    pub algo: Algo,
    /// The training seed (from the checkpoint config).
    pub seed: u64,
    /// Env steps trained.
    pub step: u64,
    /// Which model of its run this is: the final (latest) one, the best evaluated one, or an
    /// intermediate checkpoint ([`which_model`]).
    #[serde(default)]
    pub which: String,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub n_prototypes: usize,
    /// Deterministic return over the report's episodes ([`crate::evaluate::evaluate`]).
    pub evaluation: EvalResult,
    /// Training wall time to this checkpoint (config.train_seconds) and its CPU.
    #[serde(default)]
    pub train_seconds: Option<f64>,
    #[serde(default)]
    pub train_cpu: Option<String>,
    /// Null for models without prototypes (SAC).
    pub protosac: Option<ProtoSection>,
    pub timing: Timing,
    #[serde(skip)]
    pub figures: Figures,
}

/// A checkpoint found under a `--models` directory that could not be loaded.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Skipped {
    pub path: String,
    pub error: String,
}

/// The whole report, as report.json holds it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Report {
    pub format: String,
    pub generator: String,
    pub options: ReportOptions,
    pub models: Vec<ModelReport>,
    pub skipped: Vec<Skipped>,
    /// Models grouped by (env, algo), aggregated across seeds (paper Tables 2–3).
    pub comparison: Vec<ComparisonRow>,
    /// The paper's values for the envs in this report (Tables 2–3, Figure 5).
    pub paper: Vec<paper::PaperEnv>,
    /// The paper's Table 5 from the runs' own training times.
    #[serde(default)]
    pub training_times: Vec<compare::TrainingTimeRow>,
    /// Wall time of computing everything (loading, metrics, figures), seconds.
    pub elapsed_s: f64,
}

/// Progress of [`build`], for progress bars. Every method has a no-op default.
pub trait ReportProgress: Sync {
    /// Step `step` of model `model` (k-th of n) starts; it has `total` units (1: no sub-steps).
    fn begin(&self, _model: &str, _k: usize, _n: usize, _step: &str, _total: usize) {}
    /// `done` of the step's `total` units are done.
    fn advance(&self, _done: usize, _total: usize) {}
    /// The step ended.
    fn end(&self) {}
    /// A model is done.
    fn model_done(&self, _m: &ModelReport) {}
}

/// Progress that shows nothing.
pub struct Quiet;
impl ReportProgress for Quiet {}

/// The checkpoints of `dir`: every `*.safetensors` below it, sorted, skipping `checkpoints/`
/// folders (a run's intermediate checkpoints; name those with a model path to include them).
pub fn discover(dir: &Path) -> Result<Vec<PathBuf>> {
    fn walk(d: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
        let entries = std::fs::read_dir(d).map_err(|e| ExplainError::io(d, e))?;
        for e in entries {
            let e = e.map_err(|e| ExplainError::io(d, e))?;
            let p = e.path();
            let ft = e.file_type().map_err(|e| ExplainError::io(&p, e))?;
            if ft.is_dir() {
                if p.file_name().is_some_and(|n| n != "checkpoints") {
                    walk(&p, out)?;
                }
            } else if p.extension().is_some_and(|x| x == "safetensors") {
                out.push(p);
            }
        }
        Ok(())
    }
    if !dir.is_dir() {
        return Err(ExplainError::invalid(format!("{} is not a directory", dir.display())));
    }
    let mut out = Vec::new();
    walk(dir, &mut out)?;
    out.sort();
    Ok(out)
}

/// The id of a checkpoint: for a file under a models directory, its path below the directory
/// without `.safetensors`, components joined by `:` (as the server names it, e.g.
/// `Pendulum-v1-protosac-seed0:agent`); for a file named alone, its file stem, prefixed by its
/// folder when the stem is `agent` (as `protosac train` names every checkpoint).
pub fn model_id(path: &Path, root: Option<&Path>) -> String {
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    if let Some(rel) = root.and_then(|r| path.strip_prefix(r).ok()) {
        let rel = rel.with_extension("");
        return rel.components().map(|c| c.as_os_str().to_string_lossy()).collect::<Vec<_>>().join(":");
    }
    match path.parent().and_then(|p| p.file_name()) {
        Some(dir) if stem == "agent" => format!("{}:{stem}", dir.to_string_lossy()),
        _ => stem,
    }
}

/// Makes ids unique in order: a repeated id gets `#2`, `#3`, ….
pub fn dedup_ids(sources: &mut [ModelSource]) {
    let mut seen = std::collections::HashMap::<String, usize>::new();
    for s in sources.iter_mut() {
        let n = seen.entry(s.id.clone()).or_insert(0);
        *n += 1;
        if *n > 1 {
            s.id = format!("{}#{n}", s.id);
        }
    }
}

/// Drift by τ rank, as a line chart (x = 0 is the prototype with the largest τ).
fn drift_svg(cards: &[PrototypeCard]) -> Option<String> {
    let points: Vec<(f64, f64)> =
        cards.iter().enumerate().filter_map(|(r, c)| c.drift.map(|d| (r as f64, d as f64))).collect();
    if points.is_empty() {
        return None;
    }
    Some(
        LineChart {
            title: "Drift of each prototype from its nearest real state".into(),
            x_label: "prototype rank by τ (0 = largest τ)".into(),
            y_label: "‖p_i − f_s(nearest state)‖₂".into(),
            series: vec![Series { label: "drift".into(), points, band: None, dashed: false }],
            markers: Vec::new(),
        }
        .to_svg(),
    )
}

fn timed<T>(acc: &mut f64, f: impl FnOnce() -> T) -> T {
    let t = Instant::now();
    let r = f();
    *acc += t.elapsed().as_secs_f64();
    r
}

/// Computes the report of one loaded model (`src` names it).
pub fn model_report(
    src: &ModelSource,
    model: &Model,
    opts: &ReportOptions,
    k: usize,
    n: usize,
    progress: &dyn ReportProgress,
) -> Result<ModelReport> {
    let t0 = Instant::now();
    let mut timing = Timing::default();
    let step = |name: &str, total: usize| progress.begin(&src.id, k, n, name, total);
    let env = model.info.env_id.clone();

    step("evaluation", 1);
    let evaluation = timed(&mut timing.evaluation_s, || evaluate(model, &env, opts.episodes, opts.seed));
    progress.end();
    let evaluation = evaluation?;

    let mut figures = Figures::default();
    let protosac = match model.proto() {
        None => None,
        Some(net) => {
            step("fidelity", 1);
            let fid = timed(&mut timing.fidelity_s, || fidelity(model, opts.episodes, opts.seed));
            progress.end();
            let fid = fid?;

            let pruning = match opts.pruning_episodes {
                None => None,
                Some(e) => {
                    step("pruning sweep", net.n);
                    let cancel = AtomicBool::new(false);
                    let advance = |done: usize, total: usize| progress.advance(done, total);
                    let sweep = timed(&mut timing.pruning_s, || {
                        pruning_sweep(model, e, opts.seed, None, &advance, &cancel)
                    });
                    progress.end();
                    Some(sweep?)
                }
            };

            step("prototypes and figures", 1);
            let t = Instant::now();
            let prototypes = gallery(model, None)?;
            let top: Vec<usize> = prototypes.iter().take(opts.top).map(|c| c.index).collect();
            let space = &model.info.action_space;
            for &i in &top {
                figures.prototypes.push(PrototypeFigure {
                    index: i,
                    state_png: state_png(model, i)?,
                    gaussian_svg: plots::gaussian_svg(net, i, space),
                });
            }
            figures.tau_svg = Some(plots::importance_svg(net));
            figures.curves_svg = Some(plots::curves_svg(&fid));
            figures.pruning_svg = pruning.as_ref().map(plots::pruning_svg);
            figures.drift_svg = drift_svg(&prototypes);
            timing.figures_s = t.elapsed().as_secs_f64();
            progress.end();
            Some(ProtoSection {
                head: HeadKind::of(net),
                distribution: net.distribution(),
                importance: ImportanceSummary::of(
                    match net.head {
                        Head::Mixture { .. } => "tau",
                        Head::Linear { .. } => "prediction_weight_norm",
                    },
                    &net.importance(),
                    opts.top,
                ),
                drift: DriftSummary::of(&prototypes),
                fidelity: fid,
                pruning,
                top,
                prototypes,
            })
        }
    };
    timing.total_s = t0.elapsed().as_secs_f64();
    Ok(ModelReport {
        id: src.id.clone(),
        path: src.path.display().to_string(),
        env,
        algo: model.info.algo,
        seed: model.info.seed,
        step: model.info.step,
        which: which_model(&src.path, &model.info),
        obs_dim: model.obs_dim(),
        act_dim: model.act_dim(),
        n_prototypes: model.n_prototypes(),
        evaluation,
        train_seconds: model.info.train_seconds,
        train_cpu: model.info.train_cpu.clone(),
        protosac,
        timing,
        figures,
    })
}

/// How [`which_model`] starts for a run's `best.safetensors`.
const BEST_MODEL: &str = "best model of its run";

impl ModelReport {
    /// Whether this is a run's best evaluated model (`best.safetensors`), not its final one.
    pub fn is_best(&self) -> bool {
        self.which.starts_with(BEST_MODEL)
    }
}

/// What a report says a checkpoint is, so a best model is never taken for the final one:
/// `best.safetensors` carries the evaluation that chose it, `agent.safetensors` is the run's
/// latest (its final model once training ended), `step_N` an intermediate checkpoint.
pub fn which_model(path: &Path, info: &crate::model::ModelInfo) -> String {
    let file = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    match &info.evaluation {
        Some(e) => format!(
            "{BEST_MODEL} ({file}): chosen by the evaluation at step {} during training, {:.2} ± {:.2} over {} episodes",
            e.step, e.mean, e.std, e.episodes
        ),
        None if file == "agent.safetensors" => format!("final model of its run ({file}, step {})", info.step),
        None if file.starts_with("step_") => format!("intermediate checkpoint ({file})"),
        None => format!("{file}, step {}", info.step),
    }
}

/// Computes the report of `sources` in order. A model in `optional` that fails to load is
/// listed in `skipped` (a directory scan may meet a file that is not a checkpoint); any other
/// failure is an error naming the model.
pub fn build(
    sources: &[ModelSource],
    optional: &[ModelSource],
    opts: &ReportOptions,
    progress: &dyn ReportProgress,
) -> Result<Report> {
    opts.validate()?;
    if sources.is_empty() && optional.is_empty() {
        return Err(ExplainError::invalid("no models to report on"));
    }
    let t0 = Instant::now();
    let n = sources.len() + optional.len();
    let mut models = Vec::with_capacity(n);
    let mut skipped = Vec::new();
    for (k, src) in sources.iter().chain(optional).enumerate() {
        progress.begin(&src.id, k + 1, n, "loading", 1);
        let t = Instant::now();
        let model = Model::load(&src.path);
        progress.end();
        let model = match model {
            Ok(m) => m,
            Err(e) if k >= sources.len() => {
                skipped.push(Skipped { path: src.path.display().to_string(), error: e.to_string() });
                continue;
            }
            Err(e) => return Err(e),
        };
        let load_s = t.elapsed().as_secs_f64();
        let mut m = model_report(src, &model, opts, k + 1, n, progress)
            .map_err(|e| ExplainError::invalid(format!("{} ({}): {e}", src.id, src.path.display())))?;
        m.timing.load_s = load_s;
        m.timing.total_s += load_s;
        progress.model_done(&m);
        models.push(m);
    }
    if models.is_empty() {
        return Err(ExplainError::invalid(format!(
            "none of the {} checkpoints could be loaded (first: {})",
            skipped.len(),
            skipped.first().map(|s| format!("{}: {}", s.path, s.error)).unwrap_or_default()
        )));
    }
    let comparison = compare::compare(&models);
    let training_times = compare::training_times(&models);
    let mut envs: Vec<&str> = Vec::new();
    for m in &models {
        if !envs.contains(&m.env.as_str()) {
            envs.push(&m.env);
        }
    }
    let paper = envs.into_iter().filter_map(paper::for_env).collect();
    Ok(Report {
        format: FORMAT.into(),
        generator: format!("protosac-inspector {}", env!("CARGO_PKG_VERSION")),
        options: opts.clone(),
        models,
        skipped,
        comparison,
        paper,
        training_times,
        elapsed_s: t0.elapsed().as_secs_f64(),
    })
}

/// report.json: the report with every number (figures are in the HTML).
pub fn to_json(report: &Report) -> String {
    serde_json::to_string_pretty(report).expect("a report serialises")
}

/// The files [`write`] wrote.
#[derive(Clone, Debug)]
pub struct Written {
    pub html: PathBuf,
    pub json: PathBuf,
    pub markdown: PathBuf,
    pub assets: Vec<PathBuf>,
}

/// Writes report.json, report.md (its figures under `assets/`) and the self-contained
/// report.html into `dir`, creating it.
pub fn write(report: &Report, dir: &Path) -> Result<Written> {
    let io = |p: &Path, e: std::io::Error| ExplainError::io(p, e);
    std::fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
    let mut assets = Vec::new();
    for (rel, bytes) in markdown::assets(report) {
        let p = dir.join(&rel);
        if let Some(parent) = p.parent() {
            std::fs::create_dir_all(parent).map_err(|e| io(parent, e))?;
        }
        std::fs::write(&p, bytes).map_err(|e| io(&p, e))?;
        assets.push(p);
    }
    let put = |name: &str, text: String| -> Result<PathBuf> {
        let p = dir.join(name);
        std::fs::write(&p, text).map_err(|e| io(&p, e))?;
        Ok(p)
    };
    Ok(Written {
        json: put("report.json", to_json(report))?,
        markdown: put("report.md", markdown::render(report))?,
        html: put("report.html", html::render(report))?,
        assets,
    })
}

/// `mean ± std` with `d` decimals ("—" for NaN).
/// `fmt_ms`, or "—" when absent.
pub fn opt_ms(m: &Option<MeanStd>, d: usize) -> String {
    m.as_ref().map(|m| fmt_ms(m, d)).unwrap_or_else(|| "—".into())
}

pub fn fmt_ms(m: &MeanStd, d: usize) -> String {
    if m.mean.is_nan() {
        return "—".into();
    }
    format!("{:.d$} ± {:.d$}", m.mean, m.std)
}

/// An aggregate across `n` models: `mean ± std`, or the one model's value alone when n = 1
/// ("—" when absent).
pub fn fmt_across(m: Option<&MeanStd>, n: usize, d: usize) -> String {
    match m {
        None => "—".into(),
        Some(m) if n == 1 => fmt_f(m.mean, d),
        Some(m) => fmt_ms(m, d),
    }
}

/// A number with `d` decimals ("—" for NaN).
pub fn fmt_f(v: f64, d: usize) -> String {
    if v.is_nan() {
        "—".into()
    } else {
        format!("{v:.d$}")
    }
}

/// The Table 5 rows as text cells (HTML and Markdown show the same values): env, steps, SAC
/// minutes, ProtoSAC minutes, ratio, paper SAC, paper ProtoSAC, paper ratio, CPU.
pub fn training_time_cells(t: &compare::TrainingTimeRow) -> Vec<String> {
    let min = |m: &Option<MeanStd>, n: usize| match m {
        Some(m) if n > 1 => format!("{:.2} ± {:.2} ({n} runs)", m.mean, m.std),
        Some(m) => format!("{:.2}", m.mean),
        None => "—".into(),
    };
    let f = |v: Option<f64>, d: usize| v.map(|v| format!("{v:.d$}")).unwrap_or_else(|| "—".into());
    vec![
        t.env.clone(),
        t.steps.clone(),
        min(&t.sac_minutes, t.sac_models),
        min(&t.protosac_minutes, t.protosac_models),
        f(t.ratio, 2),
        f(t.paper_sac_minutes, 0),
        f(t.paper_protosac_minutes, 0),
        f(t.paper_ratio, 2),
        if t.cpus.is_empty() { "—".into() } else { t.cpus.join("; ") },
    ]
}

/// The header of [`training_time_cells`].
pub const TRAINING_TIME_HEADER: [&str; 9] = [
    "Env",
    "Steps",
    "SAC (min)",
    "ProtoSAC (min)",
    "ProtoSAC / SAC",
    "Paper SAC (min)",
    "Paper ProtoSAC (min)",
    "Paper ratio",
    "Our CPU",
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_follow_the_server_and_train() {
        let root = Path::new("/runs");
        assert_eq!(model_id(Path::new("/runs/a/agent.safetensors"), Some(root)), "a:agent");
        assert_eq!(model_id(Path::new("/x/run1/agent.safetensors"), None), "run1:agent");
        assert_eq!(model_id(Path::new("/x/pendulum-sac.safetensors"), None), "pendulum-sac");
        let mut s = vec![
            ModelSource { id: "a".into(), path: "1".into() },
            ModelSource { id: "a".into(), path: "2".into() },
            ModelSource { id: "b".into(), path: "3".into() },
        ];
        dedup_ids(&mut s);
        assert_eq!(s.iter().map(|s| s.id.as_str()).collect::<Vec<_>>(), ["a", "a#2", "b"]);
    }

    #[test]
    fn tau_summary() {
        let t = ImportanceSummary::of("tau", &[1.0, 1.0, 2.0], 1);
        assert_eq!(t.sum, 4.0);
        assert_eq!(t.top_share, 0.5);
        assert!((t.effective_number - 16.0 / 6.0).abs() < 1e-12);
        assert_eq!(ImportanceSummary::of("tau", &[3.0; 4], 2).effective_number, 4.0);
    }

    #[test]
    fn options_are_checked_against_the_metric_limits() {
        let mut o =
            ReportOptions { episodes: 30, pruning_episodes: Some(30), seed: 0, top: 4, title: String::new() };
        assert!(o.validate().is_ok());
        o.pruning_episodes = Some(MAX_PRUNING_EPISODES + 1);
        assert!(o.validate().unwrap_err().to_string().contains("pruning episodes"));
        o.pruning_episodes = None;
        o.episodes = 0;
        assert!(o.validate().is_err());
    }
}
