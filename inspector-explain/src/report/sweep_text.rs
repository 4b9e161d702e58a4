//! The sweep part of a report as [`Table`]s, rendered by html.rs and markdown.rs alike: each
//! curve figure's numbers (step by step, and the final returns beside the report's own
//! evaluation of the final models) and every cell of every sweep with its status.

use super::curves::CurveFigure;
use super::data::Report;
use super::sweep_input::SweepReport;
use super::text::{fmt_ms, Table};
use crate::fidelity::MeanStd;

/// `mean ± std (n)` of a curve point.
fn point(mean: f64, std: f64, n: usize) -> String {
    format!("{} (n={n})", fmt_ms(&MeanStd { mean, std }, 2))
}

/// A figure's curves step by step: one row per step any of them has, one column per curve
/// ("—" where a curve has no value at that step).
pub fn curve_table(r: &Report, f: &CurveFigure) -> Table {
    let curves: Vec<_> = f.curves.iter().map(|&k| &r.learning_curves[k]).collect();
    let labels: Vec<String> = curves.iter().map(|c| c.label()).collect();
    let mut cols: Vec<(&str, bool)> = vec![("Step", true)];
    cols.extend(labels.iter().map(|l| (l.as_str(), true)));
    let mut t = Table::new(&cols);
    let mut steps: Vec<u64> = curves.iter().flat_map(|c| c.steps.iter().copied()).collect();
    steps.sort_unstable();
    steps.dedup();
    for step in steps {
        let mut row = vec![step.to_string()];
        row.extend(curves.iter().map(|c| match c.steps.iter().position(|&s| s == step) {
            Some(k) => point(c.mean[k], c.std[k], c.n_seeds),
            None => "—".into(),
        }));
        t.push(row);
    }
    t
}

/// A figure's final returns: per curve its last shared evaluation during training and the
/// report's own evaluation of the same cells' final models (Table 2's number, across seeds).
pub fn final_table(r: &Report, f: &CurveFigure) -> Table {
    let mut t = Table::new(&[
        ("Curve", false),
        ("Variant", false),
        ("Seeds", true),
        ("Last shared step", true),
        ("Return there (training evaluation)", true),
        ("Final models' return (this report)", true),
    ]);
    for &k in &f.curves {
        let c = &r.learning_curves[k];
        let last = c.last();
        let row = r.comparison.iter().find(|row| {
            row.env == c.env && row.algo == c.algo && row.variant.as_deref() == Some(c.variant.as_str())
        });
        t.push(vec![
            c.label(),
            c.variant.clone(),
            format!("{} ({})", c.n_seeds, c.seeds.iter().map(u64::to_string).collect::<Vec<_>>().join(", ")),
            last.map(|(s, _)| s.to_string()).unwrap_or_else(|| "—".into()),
            last.map(|(_, m)| point(m.mean, m.std, c.n_seeds)).unwrap_or_else(|| "—".into()),
            row.map(|row| point(row.return_across_seeds.mean, row.return_across_seeds.std, row.models.len()))
                .unwrap_or_else(|| "—".into()),
        ]);
    }
    t
}

/// The notes of a figure's curves whose seeds' evaluations differ (empty when none).
pub fn curve_notes(r: &Report, f: &CurveFigure) -> Vec<String> {
    f.curves
        .iter()
        .filter_map(|&k| {
            let c = &r.learning_curves[k];
            c.note.as_ref().map(|n| format!("{}: {n}.", c.label()))
        })
        .collect()
}

/// How the curves are made, under each figure.
pub const CURVES_NOTE: &str = "Each line: mean over the seeds of each periodic evaluation's mean return during training (evaluations.csv: deterministic episodes on env instances of their own), the band ± one population std over the seeds; only the steps every seed evaluated at. The final models' return is this report's own evaluation of the cells' agent.safetensors (mean ± std over seeds of each model's mean).";

/// Every cell of a sweep: status, model, evaluations, sweep.json's latest evaluation, notes.
pub fn cells_table(s: &SweepReport) -> Table {
    let mut t = Table::new(&[
        ("Cell", false),
        ("Env", false),
        ("Algo", false),
        ("Variant", false),
        ("Seed", true),
        ("Status", false),
        ("Model in this report", false),
        ("Evaluations", true),
        ("Latest evaluation (sweep.json)", true),
        ("Note", false),
    ]);
    for c in &s.cells {
        t.push(vec![
            c.name.clone(),
            c.env.clone(),
            c.algo.clone(),
            c.variant.clone(),
            c.seed.to_string(),
            c.status.as_str().into(),
            c.model.clone().unwrap_or_else(|| "— (not done)".into()),
            c.evaluations.map(|n| n.to_string()).unwrap_or_else(|| "—".into()),
            c.latest_eval
                .as_ref()
                .map(|e| format!("{} at step {}", fmt_ms(&MeanStd { mean: e.mean, std: e.std }, 2), e.step))
                .unwrap_or_else(|| "—".into()),
            c.note.clone().unwrap_or_default(),
        ]);
    }
    t
}

/// The sentence above a sweep's cells.
pub fn cells_summary(s: &SweepReport) -> String {
    let not_done = s.cells.iter().filter(|c| c.status != crate::sweep::CellStatus::Done).count();
    format!(
        "{}: {} cell(s): {}.{}",
        s.dir,
        s.cells.len(),
        s.counts(),
        if not_done > 0 {
            format!(" The {not_done} cell(s) not done have no model and no curve in this report.")
        } else {
            String::new()
        }
    )
}
