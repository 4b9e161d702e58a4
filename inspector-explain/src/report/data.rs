//! The report's data: what report.json holds for each checkpoint and for the whole report
//! (every number, in the server's JSON shapes), the summaries of importance and drift, and
//! the rendered figures that only the HTML and Markdown carry.

use super::compare::{self, ComparisonRow};
use super::curves::{CurveFigure, LearningCurve};
use super::paper;
use super::sources::ReportOptions;
use super::sweep_input::SweepReport;
use crate::breakdown::HeadKind;
use crate::config::Algo;
use crate::evaluate::EvalResult;
use crate::fidelity::{FidelityReport, MeanStd};
use crate::gallery::PrototypeCard;
use crate::model::Distribution;
use crate::pruning::PruningSweep;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The `format` field of report.json.
pub const FORMAT: &str = "protosac-report/1";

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
    /// [`crate::plots::gaussian_svg`], as the server's `gaussian.svg` (none without per-prototype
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
    /// The sweep variant it was trained as (`default`, `no-orth`, `prototypes=10`, …) for a
    /// model from `--sweep`; `None` for a model named or found otherwise.
    #[serde(default)]
    pub variant: Option<String>,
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
    /// Learning curves of the sweeps' done training cells (Figures 2, 6, 7), mean ± std over
    /// seeds per (env, algo, variant).
    #[serde(default)]
    pub learning_curves: Vec<LearningCurve>,
    /// Every cell of every `--sweep`, done or not.
    #[serde(default)]
    pub sweeps: Vec<SweepReport>,
    /// Wall time of computing everything (loading, metrics, figures), seconds.
    pub elapsed_s: f64,
    /// The curve figures (only the HTML and Markdown carry them).
    #[serde(skip)]
    pub curve_figures: Vec<CurveFigure>,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tau_summary() {
        let t = ImportanceSummary::of("tau", &[1.0, 1.0, 2.0], 1);
        assert_eq!(t.sum, 4.0);
        assert_eq!(t.top_share, 0.5);
        assert!((t.effective_number - 16.0 / 6.0).abs() < 1e-12);
        assert_eq!(ImportanceSummary::of("tau", &[3.0; 4], 2).effective_number, 4.0);
    }
}
