//! The text both writers print: numbers with their decimals, mean ± std, a prototype card's
//! facts, and every table of the report as a [`Table`] (header, cells, numeric columns) that
//! html.rs and markdown.rs only render, so report.html and report.md show the same values
//! under the same labels.

use super::compare;
use super::data::{ModelReport, ProtoSection, Report};
use crate::breakdown::HeadKind;
use crate::fidelity::{FidelityReport, MeanStd};
use crate::gallery::PrototypeCard;
use crate::model::Distribution;
use crate::pruning::PruningSweep;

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

/// What the report covers, as its opening sentence says it (without the closing full stop).
pub fn scope(r: &Report) -> String {
    let o = &r.options;
    format!(
        "{} model(s); evaluation and fidelity over {} deterministic episodes (episode i reset with seed {} + i); {}; top {} prototypes by importance (τ, or ‖W·i‖₂ for a Shared-PW-Net)",
        r.models.len(),
        o.episodes,
        o.seed,
        match o.pruning_episodes {
            Some(e) => format!("pruning sweep over {e} episodes per k"),
            None => "no pruning sweep".into(),
        },
        o.top
    )
}

/// `[a, b, …]` with `d` decimals.
pub fn vec_text(v: &[f32], d: usize) -> String {
    let parts: Vec<String> = v.iter().map(|x| format!("{x:.d$}")).collect();
    format!("[{}]", parts.join(", "))
}

/// [`fmt_ms`], or "—" when absent.
pub fn opt_ms(m: &Option<MeanStd>, d: usize) -> String {
    m.as_ref().map(|m| fmt_ms(m, d)).unwrap_or_else(|| "—".into())
}

/// `mean ± std` with `d` decimals ("—" for NaN).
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

/// One table of the report, format-free: each writer renders it (escaping its own way), so the
/// labels and numbers are written once.
pub struct Table {
    pub header: Vec<String>,
    /// Per column: numbers, right-aligned in both formats (text columns are left-aligned).
    pub numeric: Vec<bool>,
    pub rows: Vec<Vec<Cell>>,
}

/// A table cell.
pub enum Cell {
    Text(String),
    /// A check's outcome, "passed" or "failed" (the HTML colours it).
    Verdict(bool),
    /// Models with their training seeds, `id (seed)` each (the HTML links each to its section).
    Models(Vec<(String, u64)>),
}

impl Cell {
    /// The cell as plain text, for the formats without links or colour.
    pub fn text(&self) -> String {
        match self {
            Cell::Text(s) => s.clone(),
            Cell::Verdict(v) => verdict(*v).into(),
            Cell::Models(ms) => ms.iter().map(|(m, s)| format!("{m} ({s})")).collect::<Vec<_>>().join(", "),
        }
    }
}

/// "passed" or "failed".
pub fn verdict(passed: bool) -> &'static str {
    if passed {
        "passed"
    } else {
        "failed"
    }
}

impl Table {
    /// An empty table with these (label, numeric) columns.
    pub(super) fn new(cols: &[(&str, bool)]) -> Self {
        Self {
            header: cols.iter().map(|(h, _)| (*h).to_string()).collect(),
            numeric: cols.iter().map(|(_, n)| *n).collect(),
            rows: Vec::new(),
        }
    }

    /// Appends a row of text cells.
    pub(super) fn push(&mut self, cells: Vec<String>) {
        self.rows.push(cells.into_iter().map(Cell::Text).collect());
    }

    /// A two-column (label, value) table.
    fn facts(rows: Vec<(&str, Cell)>) -> Self {
        let mut t = Self::new(&[("Metric", false), ("Value", true)]);
        t.rows = rows.into_iter().map(|(k, v)| vec![Cell::Text(k.into()), v]).collect();
        t
    }
}

/// An optional count as text ("—" when absent).
fn opt_n(v: Option<usize>) -> String {
    v.map(|k| k.to_string()).unwrap_or_else(|| "—".into())
}

/// The comparison across models (paper Tables 2–3), one row per env and algo.
pub fn comparison_table(r: &Report) -> Table {
    // A sweep's variants are a column of their own, so an ablation row is never read as the
    // default (reports without sweeps keep their columns).
    let variants = r.comparison.iter().any(|c| c.variant.is_some());
    let mut cols = vec![("Env", false), ("Algo", false)];
    if variants {
        cols.push(("Variant", false));
    }
    cols.extend([
        ("Models (seed)", false),
        ("Steps", true),
        ("Return, across seeds", true),
        ("Return, all episodes", true),
        ("Paper return (Table 2)", true),
        ("Fidelity, across seeds", true),
        ("Fidelity, all states", true),
        ("Paper fidelity (Table 3)", true),
        ("Deletion AUC (random)", true),
        ("Insertion AUC (random)", true),
        ("Gap top-1 − bottom-1", true),
        ("Prototypes kept for 95%", true),
        ("Paper (Fig. 5)", true),
        ("Randomisation passed", true),
    ]);
    let mut t = Table::new(&cols);
    for c in &r.comparison {
        let mut row = vec![Cell::Text(c.env.clone()), Cell::Text(c.algo.as_str().into())];
        if variants {
            row.push(Cell::Text(c.variant.clone().unwrap_or_else(|| "—".into())));
        }
        row.extend([
            Cell::Models(c.models.iter().cloned().zip(c.seeds.iter().copied()).collect()),
            Cell::Text(c.steps_cell()),
        ]);
        row.extend(c.value_cells().into_iter().map(Cell::Text));
        t.rows.push(row);
    }
    t
}

/// What the comparison's columns mean.
pub const COMPARISON_NOTE: &str = "Across seeds: mean ± std (population) over the group's models of each model's mean. All episodes / all states: mean ± std pooled over every episode (return) or visited state (fidelity) of the group — for a single model exactly its own mean ± std, the form of the paper's Tables 2 and 3. AUCs: deletion/insertion curves over prototypes by per-state weight, random order in parentheses. Prototypes kept for 95%: the smallest number kept (least important removed first: smallest τ, or ‖W·i‖₂) whose return is ≥ R₀ − 0.05·|R₀|.";

/// The paper's own values per env (Tables 2–4, Figure 5).
pub fn paper_table(r: &Report) -> Table {
    let mut t = Table::new(&[
        ("Env", false),
        ("SAC", true),
        ("Shared-PW-Net", true),
        ("ProtoSAC", true),
        ("Fidelity Shared-PW-Net", true),
        ("Fidelity ProtoSAC", true),
        ("Prototypes sufficient", true),
        ("Training timesteps", true),
    ]);
    for p in &r.paper {
        t.push(vec![
            p.env.clone(),
            opt_ms(&p.return_sac, 2),
            opt_ms(&p.return_shared_pw_net, 2),
            opt_ms(&p.return_protosac, 2),
            opt_ms(&p.fidelity_shared_pw_net, 3),
            opt_ms(&p.fidelity_protosac, 3),
            opt_n(p.prototypes_sufficient),
            opt_n(p.timesteps),
        ]);
    }
    t
}

/// Where the paper's values come from.
pub fn paper_note() -> String {
    format!(
        "Source: {}. Returns: Table 2 (30 simulations); fidelity: Table 3; prototypes sufficient: Section 5 on Figure 5; timesteps: Table 4.",
        super::paper::SOURCE
    )
}

/// Training time beside the paper's Table 5.
pub fn training_time_table(r: &Report) -> Table {
    let cols: Vec<(&str, bool)> =
        TRAINING_TIME_HEADER.iter().enumerate().map(|(k, h)| (*h, k != 0 && k != 8)).collect();
    let mut t = Table::new(&cols);
    for row in &r.training_times {
        t.push(training_time_cells(row));
    }
    t
}

/// How to read the training times.
pub fn training_time_note() -> String {
    format!(
        "Ours: wall time of each run's training loop (config.train_seconds, evaluations during training left out) on the CPU named. The paper's: Table 5 on {}, at Table 4's timesteps. Compare the ratios, not the minutes: machines and step budgets differ.",
        super::paper::TABLE5_MACHINE
    )
}

/// A model's evaluation (Table 2) with `seed` the report's first episode seed.
pub fn evaluation_table(m: &ModelReport, seed: u64) -> Table {
    let e = &m.evaluation;
    let n = e.returns.len();
    let (lo, hi) =
        e.returns.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
    let len = e.lengths.iter().sum::<usize>() as f64 / e.lengths.len().max(1) as f64;
    let seeds = match n {
        0 => "0".to_string(),
        n => format!("{n} ({seed}…{})", seed + n as u64 - 1),
    };
    Table::facts(vec![
        ("Return, mean ± std", Cell::Text(fmt_ms(&MeanStd { mean: e.mean, std: e.std }, 2))),
        ("Episodes (seeds)", Cell::Text(seeds)),
        ("Min / max return", Cell::Text(if n == 0 { "—".into() } else { format!("{lo:.2} / {hi:.2}") })),
        ("Mean episode length", Cell::Text(format!("{len:.1}"))),
    ])
}

/// The fidelity metrics (Table 3) and the randomisation check.
pub fn fidelity_table(p: &ProtoSection) -> Table {
    let f = &p.fidelity;
    let rz = &f.randomization;
    let shuffled = if p.head == HeadKind::Linear { "the prototypes against W's columns" } else { "τ" };
    let shuffled = format!("Randomisation: mean TV of the weights with {shuffled} shuffled");
    let text = Cell::Text;
    Table::facts(vec![
        ("Deviation without the most active prototype (paper metric)", text(fmt_ms(&f.fidelity, 4))),
        ("States (visited by the deterministic policy)", text(f.n_states.to_string())),
        (
            "Deletion AUC (by weight / random order)",
            text(format!("{} / {}", fmt_f(f.deletion.auc, 4), fmt_f(f.deletion_random.auc, 4))),
        ),
        (
            "Insertion AUC (by weight / random order)",
            text(format!("{} / {}", fmt_f(f.insertion.auc, 4), fmt_f(f.insertion_random.auc, 4))),
        ),
        (&shuffled, text(format!("{} (needs ≥ {})", fmt_f(rz.mean_weight_tv, 4), rz.min_tv))),
        (
            "Randomisation: most active prototype changed",
            text(format!("{:.1}% of states", 100.0 * rz.most_active_changed)),
        ),
        ("Randomisation: action deviation", text(fmt_f(rz.action_deviation, 4))),
        ("Randomisation check", Cell::Verdict(rz.passed)),
    ])
}

/// The action deviation after removing the top-k and the bottom-k prototypes, and their gap.
pub fn gap_table(f: &FidelityReport) -> Table {
    let mut t = Table::new(&[("k", true), ("Remove top-k", true), ("Remove bottom-k", true), ("Gap", true)]);
    for g in &f.top_bottom {
        t.push(vec![g.k.to_string(), fmt_f(g.remove_top, 4), fmt_f(g.remove_bottom, 4), fmt_f(g.gap, 4)]);
    }
    t
}

/// The pruning sweep's sentence: how many prototypes keep 95% of the return (passed through
/// `strong`, each writer's emphasis), and the threshold. Only numbers and fixed text: nothing in
/// it needs escaping.
pub fn pruning_summary(s: &PruningSweep, strong: impl Fn(String) -> String) -> String {
    let full = s.points.first().filter(|pt| pt.removed == 0);
    format!(
        "Smallest number of prototypes keeping 95% of the return: {} of {} (full model {}; threshold R₀ − 0.05·|R₀| = {}).",
        strong(opt_n(s.smallest_kept_95)),
        s.n_prototypes,
        full.map(|pt| fmt_ms(&MeanStd { mean: pt.mean, std: pt.std }, 2)).unwrap_or_else(|| "—".into()),
        full.map(|pt| format!("{:.2}", pt.mean - 0.05 * pt.mean.abs())).unwrap_or_else(|| "—".into()),
    )
}

/// The return at every k of the pruning sweep (Figure 5).
pub fn pruning_table(s: &PruningSweep) -> Table {
    let mut t = Table::new(&[("Removed", true), ("Kept", true), ("Return", true)]);
    for pt in &s.points {
        t.push(vec![
            pt.removed.to_string(),
            pt.kept.to_string(),
            fmt_ms(&MeanStd { mean: pt.mean, std: pt.std }, 2),
        ]);
    }
    t
}

/// The importance and drift sentence under "{sym} distribution and drift".
pub fn importance_summary(p: &ProtoSection) -> String {
    let t = &p.importance;
    format!(
        "{sym}: min {:.4}, mean {:.4}, max {:.4}; the top {} hold {:.1}% of the sum; effective number (Σ v)²/Σ v² = {:.2} of {}.{}",
        t.min,
        t.mean,
        t.max,
        p.top.len(),
        100.0 * t.top_share,
        t.effective_number,
        t.values.len(),
        match &p.drift {
            Some(d) => format!(
                " Drift from the nearest real state: mean {:.4} ± {:.4}, max {:.4} over {} prototypes.",
                d.mean, d.std, d.max, d.n
            ),
            None => " The checkpoint records no drift.".into(),
        },
        sym = t.symbol(),
    )
}

/// Every prototype with its [`card_facts`], in the report's order (by importance).
pub fn prototype_table(p: &ProtoSection) -> Table {
    let facts: Vec<_> = p.prototypes.iter().map(|c| card_facts(p, c)).collect();
    let mut cols = vec![("Index", true)];
    // A fact is a numeric column when it is one number (or absent) for every prototype: τ,
    // drift, source step, but not the vectors.
    cols.extend(facts.first().into_iter().flatten().enumerate().map(|(k, (label, _))| {
        (*label, facts.iter().all(|f| f.get(k).is_some_and(|(_, v)| v == "—" || v.parse::<f64>().is_ok())))
    }));
    let mut t = Table::new(&cols);
    for (c, f) in p.prototypes.iter().zip(facts) {
        let mut row = vec![c.index.to_string()];
        row.extend(f.into_iter().map(|(_, v)| v));
        t.push(row);
    }
    t
}
