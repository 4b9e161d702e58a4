//! Learning curves over seeds (the paper's Figure 2, and Figures 6 and 7 for the ablations):
//! each seed's evaluations during training (its run's evaluations.csv), aggregated per (env,
//! algo, variant) as mean ± std over the seeds of each evaluation's mean return, at the steps
//! every seed has. Standard deviations are population ones, as everywhere in the reports. Which
//! curves each figure shows is decided here too ([`figures`]), so the HTML, the Markdown and
//! report.json agree.

use crate::config::Algo;
use crate::fidelity::MeanStd;
use crate::plots::{LineChart, Series};
use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;

/// The variant every sweep has: the paper's configuration.
pub const DEFAULT_VARIANT: &str = "default";
/// The loss ablations of Figure 6.
pub const NO_ORTH: &str = "no-orth";
pub const NO_ENT: &str = "no-ent";
/// How a prototype-count variant (Figure 7) starts: `prototypes=N`.
pub const PROTOTYPES_PREFIX: &str = "prototypes=";

/// One seed's evaluations: (step, mean return) in step order, each step once.
#[derive(Clone, Debug, PartialEq)]
pub struct SeedCurve {
    pub seed: u64,
    /// The run it comes from (the sweep cell's name).
    pub run: String,
    pub points: Vec<(u64, f64)>,
}

/// One (env, algo, variant) curve, as report.json's `learning_curves` holds it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LearningCurve {
    pub env: String,
    pub algo: Algo,
    pub variant: String,
    /// The steps every seed evaluated at, ascending.
    pub steps: Vec<u64>,
    /// Per step: mean and population std over the seeds of each evaluation's mean return.
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    pub n_seeds: usize,
    /// The seeds and their runs, in the same order.
    pub seeds: Vec<u64>,
    pub runs: Vec<String>,
    /// How many evaluations each seed has (more than `steps.len()` where seeds differ).
    pub evaluations_per_seed: Vec<usize>,
    /// Set when the seeds' evaluations differ: which steps the curve leaves out and why.
    #[serde(default)]
    pub note: Option<String>,
}

impl LearningCurve {
    /// The last shared step's mean ± std over the seeds (`None` for an empty curve).
    pub fn last(&self) -> Option<(u64, MeanStd)> {
        let k = self.steps.len().checked_sub(1)?;
        Some((self.steps[k], MeanStd { mean: self.mean[k], std: self.std[k] }))
    }

    /// The curve's name in a figure's legend and tables.
    pub fn label(&self) -> String {
        let method = match self.algo {
            Algo::Sac => "SAC",
            Algo::ProtoSac => "ProtoSAC",
            Algo::SharedPwNet => "Shared-PW-Net",
            Algo::MixtureImitation => "mixture student",
        };
        match self.variant.as_str() {
            DEFAULT_VARIANT => method.to_string(),
            NO_ORTH => format!("{method} without L_orth"),
            NO_ENT => format!("{method} without L_ent"),
            v => match v.strip_prefix(PROTOTYPES_PREFIX) {
                Some(n) => format!("{method}, {n} prototypes"),
                None => format!("{method} ({v})"),
            },
        }
    }
}

/// Aggregates the seeds of one (env, algo, variant): at each step that every seed has, the mean
/// and std over the seeds of their mean returns. Seeds whose evaluations differ (a run cut
/// short, another `--eval-freq`) give a curve over the shared steps only, with a `note` saying so.
pub fn aggregate(env: &str, algo: Algo, variant: &str, seeds: &[SeedCurve]) -> LearningCurve {
    let mut shared: Option<BTreeSet<u64>> = None;
    for s in seeds {
        let own: BTreeSet<u64> = s.points.iter().map(|p| p.0).collect();
        shared = Some(match shared {
            None => own,
            Some(prev) => prev.intersection(&own).copied().collect(),
        });
    }
    let steps: Vec<u64> = shared.unwrap_or_default().into_iter().collect();
    let (mut mean, mut std) = (Vec::with_capacity(steps.len()), Vec::with_capacity(steps.len()));
    for &step in &steps {
        let at: Vec<f64> =
            seeds.iter().map(|s| s.points.iter().find(|p| p.0 == step).expect("a shared step").1).collect();
        let m = MeanStd::of(&at);
        mean.push(m.mean);
        std.push(m.std);
    }
    let evaluations_per_seed: Vec<usize> = seeds.iter().map(|s| s.points.len()).collect();
    let note = evaluations_per_seed.iter().any(|&n| n != steps.len()).then(|| {
        let per: Vec<String> = seeds
            .iter()
            .map(|s| match (s.points.first(), s.points.last()) {
                (Some(a), Some(b)) => format!("seed {}: {} (steps {}–{})", s.seed, s.points.len(), a.0, b.0),
                _ => format!("seed {}: none", s.seed),
            })
            .collect();
        format!(
            "the seeds' evaluations differ ({}); the curve uses the {} steps all {} seeds share",
            per.join(", "),
            steps.len(),
            seeds.len()
        )
    });
    LearningCurve {
        env: env.into(),
        algo,
        variant: variant.into(),
        steps,
        mean,
        std,
        n_seeds: seeds.len(),
        seeds: seeds.iter().map(|s| s.seed).collect(),
        runs: seeds.iter().map(|s| s.run.clone()).collect(),
        evaluations_per_seed,
        note,
    }
}

/// A figure of curves for one env.
#[derive(Clone, Debug, PartialEq)]
pub struct CurveFigure {
    /// The paper's figure number: 2 (methods), 6 (loss ablations), 7 (prototype counts).
    pub number: u8,
    pub env: String,
    pub title: String,
    /// Indices into the report's `learning_curves`, in legend order.
    pub curves: Vec<usize>,
    /// File name-safe name (`figure2-Pendulum-v1`), for report.md's asset and the HTML id.
    pub slug: String,
    pub svg: String,
}

/// The figures `curves` make, per env in order of appearance: Figure 2 with every method's
/// default variant; Figure 6 where ProtoSAC has `no-orth` or `no-ent` (beside its default);
/// Figure 7 where ProtoSAC has `prototypes=N` variants (by N, beside its default, whose count
/// `prototypes_of` gives when the report knows it from the curve's models).
pub fn figures(
    curves: &[LearningCurve],
    prototypes_of: &dyn Fn(&LearningCurve) -> Option<usize>,
) -> Vec<CurveFigure> {
    let mut envs: Vec<&str> = Vec::new();
    for c in curves {
        if !envs.contains(&c.env.as_str()) {
            envs.push(&c.env);
        }
    }
    let mut out = Vec::new();
    for env in envs {
        let of_env = |keep: &dyn Fn(&LearningCurve) -> bool| -> Vec<usize> {
            (0..curves.len()).filter(|&k| curves[k].env == env && keep(&curves[k])).collect()
        };
        let proto = |c: &LearningCurve, v: &dyn Fn(&str) -> bool| c.algo == Algo::ProtoSac && v(&c.variant);
        let methods = of_env(&|c| c.variant == DEFAULT_VARIANT);
        let ablations = of_env(&|c| proto(c, &|v| v == NO_ORTH || v == NO_ENT));
        let mut counts = of_env(&|c| proto(c, &|v| v.starts_with(PROTOTYPES_PREFIX)));
        counts.sort_by_key(|&k| prototype_count(&curves[k].variant));
        let with_default = |mut ks: Vec<usize>| {
            let default = of_env(&|c| proto(c, &|v| v == DEFAULT_VARIANT));
            ks.splice(0..0, default);
            ks
        };
        let mut push = |number: u8, what: &str, ks: Vec<usize>| {
            let title = format!("{env}: {what} (Figure {number})");
            let series = ks
                .iter()
                .map(|&k| {
                    let c = &curves[k];
                    (c, format!("{} (n={})", legend(c, number, prototypes_of(c)), c.n_seeds))
                })
                .collect::<Vec<_>>();
            let svg = chart(&title, &series);
            let slug: String = format!("figure{number}-{env}")
                .chars()
                .map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '.' { c } else { '_' })
                .collect();
            out.push(CurveFigure { number, env: env.into(), title, curves: ks, slug, svg });
        };
        if !methods.is_empty() {
            push(2, "learning curves", methods);
        }
        if !ablations.is_empty() {
            push(6, "loss ablations", with_default(ablations));
        }
        if !counts.is_empty() {
            push(7, "prototype counts", with_default(counts));
        }
    }
    out
}

/// N of a `prototypes=N` variant (unparsable ones last).
fn prototype_count(variant: &str) -> u64 {
    variant.strip_prefix(PROTOTYPES_PREFIX).and_then(|n| n.parse().ok()).unwrap_or(u64::MAX)
}

/// A curve's name in the legend of figure `number`, short enough for the chart's legend
/// column: the method in Figure 2, what differs from the default in Figures 6 and 7.
fn legend(c: &LearningCurve, number: u8, prototypes: Option<usize>) -> String {
    match (number, c.variant.as_str()) {
        (6, NO_ORTH) => "no L_orth".into(),
        (6, NO_ENT) => "no L_ent".into(),
        (7, DEFAULT_VARIANT) => match prototypes {
            Some(n) => format!("default, {n} prototypes"),
            None => "default".into(),
        },
        (7, v) => match v.strip_prefix(PROTOTYPES_PREFIX) {
            Some(n) => format!("{n} prototypes"),
            None => c.label(),
        },
        _ => c.label(),
    }
}

/// One chart of (curve, legend) pairs: mean lines with ± std bands over the seeds.
fn chart(title: &str, curves: &[(&LearningCurve, String)]) -> String {
    let series = curves
        .iter()
        .map(|(c, label)| Series {
            label: label.clone(),
            points: c.steps.iter().zip(&c.mean).map(|(&s, &m)| (s as f64, m)).collect(),
            band: Some(c.std.clone()),
            dashed: false,
        })
        .collect();
    LineChart {
        title: title.into(),
        x_label: "env steps".into(),
        y_label: "evaluation return (mean ± std over seeds)".into(),
        series,
        markers: Vec::new(),
    }
    .to_svg()
}
