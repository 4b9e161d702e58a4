//! Batch fidelity reports (`protosac report`, `protosac reproduce`): per checkpoint its return
//! and, for prototype models, fidelity, pruning and prototypes; across checkpoints the paper's
//! Tables 2, 3 and 5 beside the paper's values; written as report.json, report.md and
//! report.html; from `protosac sweep` directories also the learning curves (Figures 2, 6, 7) and
//! every cell's status. No metric is computed here: the numbers are the library's, as the server
//! serves them. Files: sources, sweep_input, evaluations_csv, gather, data, compare, curves,
//! paper, text, sweep_text, html, markdown, write; what each number means: docs/report.md.

pub mod compare;
pub mod curves;
mod data;
pub mod evaluations_csv;
mod gather;
pub mod html;
pub mod markdown;
pub mod paper;
mod sources;
mod sweep_input;
mod sweep_text;
mod text;
mod write;

pub use crate::model_id::model_id;
pub use compare::ComparisonRow;
pub use curves::{CurveFigure, LearningCurve, SeedCurve};
pub use data::{
    which_model, DriftSummary, Figures, ImportanceSummary, ModelReport, ProtoSection, PrototypeFigure,
    Report, Skipped, Timing, FORMAT,
};
pub use gather::{build, build_all, model_report, Quiet, ReportProgress};
pub use sources::{dedup_ids, discover, ModelSource, ReportOptions};
pub use sweep_input::{check_sweep_dir, read_sweeps, CellRow, SweepData, SweepModel, SweepReport};
pub use text::{
    card_facts, fmt_across, fmt_f, fmt_ms, opt_ms, scope, training_time_cells, vec_text, TRAINING_TIME_HEADER,
};
pub use write::{to_json, write, Written};
