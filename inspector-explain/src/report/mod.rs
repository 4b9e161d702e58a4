//! Batch fidelity reports (`protosac report`, `protosac reproduce`): for each checkpoint its
//! evaluation return and, for ProtoSAC, the fidelity metrics, the pruning sweep, the top-τ
//! prototypes with their source states and Gaussians, τ and drift; across checkpoints one
//! comparison table grouped by env and algo (the paper's Tables 2–3) with the paper's values
//! beside ours. Written as `report.json` (every number), `report.md` and a self-contained
//! `report.html`.
//!
//! Nothing here computes a metric of its own: the numbers come from [`crate::evaluate`],
//! [`crate::fidelity`], [`crate::pruning`] and [`crate::gallery`], the figures from
//! [`crate::plots`], exactly as the server serves them. `sources` says what to report on,
//! `gather` computes each model's [`ModelReport`] (the types: `data`), [`compare`] aggregates
//! across seeds beside the [`paper`]'s values, and `write` writes the files that [`html`] and
//! [`markdown`] render (the text they share: `text`). Everything is re-exported here.
//!
//! What each number means: `docs/report.md`.

pub mod compare;
mod data;
mod gather;
pub mod html;
pub mod markdown;
pub mod paper;
mod sources;
mod text;
mod write;

pub use crate::model_id::model_id;
pub use compare::ComparisonRow;
pub use data::{
    which_model, DriftSummary, Figures, ImportanceSummary, ModelReport, ProtoSection, PrototypeFigure,
    Report, Skipped, Timing, FORMAT,
};
pub use gather::{build, model_report, Quiet, ReportProgress};
pub use sources::{dedup_ids, discover, ModelSource, ReportOptions};
pub use text::{
    card_facts, fmt_across, fmt_f, fmt_ms, opt_ms, scope, training_time_cells, vec_text, TRAINING_TIME_HEADER,
};
pub use write::{to_json, write, Written};
