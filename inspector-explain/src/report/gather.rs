//! Gathering a report: load each checkpoint, evaluate it and, for ProtoSAC, compute its
//! fidelity, pruning sweep, gallery and figures with the same functions the server uses, then
//! aggregate across models ([`super::compare`]) and take the sweeps' curves
//! ([`super::sweep_input`]). Progress goes to a [`ReportProgress`].

use super::compare;
use super::curves;
use super::data::{
    which_model, DriftSummary, Figures, ImportanceSummary, ModelReport, ProtoSection, PrototypeFigure,
    Report, Skipped, Timing, FORMAT,
};
use super::paper;
use super::sources::{ModelSource, ReportOptions};
use super::sweep_input::SweepData;
use crate::breakdown::HeadKind;
use crate::error::{ExplainError, Result};
use crate::evaluate::evaluate;
use crate::fidelity::fidelity;
use crate::gallery::{gallery, state_png, PrototypeCard};
use crate::model::{Head, Model};
use crate::plots::{self, LineChart, Series};
use crate::pruning::pruning_sweep;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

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
        variant: None,
        train_seconds: model.info.train_seconds,
        train_cpu: model.info.train_cpu.clone(),
        protosac,
        timing,
        figures,
    })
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
    build_all(sources, optional, &SweepData::default(), opts, progress)
}

/// As [`build`], with the sweeps' final models after `sources` (each with its variant; a model
/// that fails to load is an error) and their learning curves and cells.
pub fn build_all(
    sources: &[ModelSource],
    optional: &[ModelSource],
    sweeps: &SweepData,
    opts: &ReportOptions,
    progress: &dyn ReportProgress,
) -> Result<Report> {
    opts.validate()?;
    let swept: Vec<ModelSource> = sweeps.models.iter().map(|m| m.source.clone()).collect();
    if sources.is_empty() && optional.is_empty() && swept.is_empty() {
        return Err(match sweeps.sweeps.as_slice() {
            [] => ExplainError::invalid("no models to report on"),
            s => ExplainError::invalid(format!(
                "no models to report on: no cell of the sweep(s) is done yet ({})",
                s.iter().map(|s| format!("{}: {}", s.dir, s.counts())).collect::<Vec<_>>().join("; ")
            )),
        });
    }
    let t0 = Instant::now();
    let required: Vec<&ModelSource> = sources.iter().chain(&swept).collect();
    let n = required.len() + optional.len();
    let mut models = Vec::with_capacity(n);
    let mut skipped = Vec::new();
    for (k, src) in required.iter().copied().chain(optional).enumerate() {
        progress.begin(&src.id, k + 1, n, "loading", 1);
        let t = Instant::now();
        let model = Model::load(&src.path);
        progress.end();
        let model = match model {
            Ok(m) => m,
            Err(e) if k >= required.len() => {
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
        if let Some(k) = k.checked_sub(sources.len()).filter(|&k| k < swept.len()) {
            m.variant = Some(sweeps.models[k].variant.clone());
        }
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
    let curve_figures = curves::figures(&sweeps.curves, &|c| {
        // The count of the curve's models, when they all have the same.
        let row = comparison.iter().find(|r| {
            r.env == c.env && r.algo == c.algo && r.variant.as_deref() == Some(c.variant.as_str())
        })?;
        let n = *row.n_prototypes.first()?;
        row.n_prototypes.iter().all(|&k| k == n).then_some(n)
    });
    Ok(Report {
        format: FORMAT.into(),
        generator: format!("protosac-inspector {}", env!("CARGO_PKG_VERSION")),
        options: opts.clone(),
        models,
        skipped,
        comparison,
        paper,
        training_times,
        curve_figures,
        learning_curves: sweeps.curves.clone(),
        sweeps: sweeps.sweeps.clone(),
        elapsed_s: t0.elapsed().as_secs_f64(),
    })
}
