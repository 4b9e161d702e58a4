//! The text both writers print: numbers with their decimals, mean ± std, a prototype card's
//! facts and the Table 5 cells, so that report.html and report.md show the same values.

use super::compare;
use super::data::{ProtoSection, Report};
use crate::breakdown::HeadKind;
use crate::fidelity::MeanStd;
use crate::gallery::PrototypeCard;
use crate::model::Distribution;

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
