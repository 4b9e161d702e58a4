//! The comparison across models (the paper's Tables 2–3): models grouped by (env, algo, sweep
//! variant), each group's per-model numbers aggregated as mean ± std across the group's models
//! (its seeds), with the paper's value for the same env and algo beside them. Nothing is recomputed: every
//! input is a number of a [`ModelReport`]. Standard deviations are population ones (NumPy's
//! default, as [`crate::evaluate::mean_std`] everywhere).

use super::curves::DEFAULT_VARIANT;
use super::paper;
use super::ModelReport;
use crate::config::Algo;
use crate::fidelity::MeanStd;
use serde::{Deserialize, Serialize};

/// One (env, algo) group.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ComparisonRow {
    pub env: String,
    pub algo: Algo,
    /// The sweep variant of the group's models (`None`: models from outside a sweep).
    #[serde(default)]
    pub variant: Option<String>,
    pub models: Vec<String>,
    /// Training seeds of the models, in model order.
    pub seeds: Vec<u64>,
    /// Env steps each model was trained for.
    pub steps: Vec<u64>,
    /// Mean ± std across models of each model's mean return.
    pub return_across_seeds: MeanStd,
    /// Mean ± std over every episode of every model (for one model: Table 2's number).
    pub return_episodes: MeanStd,
    /// ProtoSAC: mean ± std across models of each model's fidelity mean (Table 3's metric).
    pub fidelity_across_seeds: Option<MeanStd>,
    /// ProtoSAC: mean ± std of the per-state deviation pooled over every state of every model
    /// (for one model: its fidelity report's own mean ± std, Table 3's number).
    pub fidelity_states: Option<MeanStd>,
    pub deletion_auc: Option<MeanStd>,
    pub deletion_auc_random: Option<MeanStd>,
    pub insertion_auc: Option<MeanStd>,
    pub insertion_auc_random: Option<MeanStd>,
    /// Top-1 minus bottom-1 deviation.
    pub gap_k1: Option<MeanStd>,
    /// Smallest number of prototypes keeping 95% of the return, across the swept models.
    pub smallest_kept_95: Option<MeanStd>,
    /// Models whose randomisation check passed, of those with prototypes.
    pub randomization_passed: Option<usize>,
    pub n_prototypes: Vec<usize>,
    /// The paper's return (Table 2), fidelity (Table 3) and prototypes sufficient (Figure 5).
    pub paper_return: Option<MeanStd>,
    pub paper_fidelity: Option<MeanStd>,
    pub paper_prototypes_sufficient: Option<usize>,
}

/// Mean ± std of `xs`, `None` when empty.
fn agg(xs: impl IntoIterator<Item = f64>) -> Option<MeanStd> {
    let v: Vec<f64> = xs.into_iter().collect();
    (!v.is_empty()).then(|| MeanStd::of(&v))
}

/// Mean ± std over the union of groups given each group's (n, mean, std) (population std):
/// the mean weighted by n, the variance Σ n_i (std_i² + (mean_i − mean)²) / Σ n_i. One group
/// is returned as it is.
pub fn pooled(groups: &[(usize, f64, f64)]) -> Option<MeanStd> {
    let n: usize = groups.iter().map(|g| g.0).sum();
    if n == 0 {
        return None;
    }
    if let [(_, mean, std)] = groups {
        return Some(MeanStd { mean: *mean, std: *std });
    }
    let nf = n as f64;
    let mean = groups.iter().map(|&(k, m, _)| k as f64 * m).sum::<f64>() / nf;
    let var = groups.iter().map(|&(k, m, s)| k as f64 * (s * s + (m - mean).powi(2))).sum::<f64>() / nf;
    Some(MeanStd { mean, std: var.sqrt() })
}

/// Whether `variant` is the paper's configuration: a model named outside a sweep (`None`) or a
/// sweep's `default` cell. Only these sit beside the paper's numbers and in Table 5.
pub fn is_default_variant(variant: Option<&str>) -> bool {
    variant.is_none_or(|v| v == DEFAULT_VARIANT)
}

/// Groups `models` by (env, algo, variant): envs in order of first appearance, then SAC,
/// ProtoSAC, Shared-PW-Net and the mixture student ([`Algo`]'s order), then models outside a
/// sweep, the sweep's `default` and the other variants in order of appearance. A sweep's
/// ablations are rows of their own, never averaged with the default.
pub fn compare(models: &[ModelReport]) -> Vec<ComparisonRow> {
    let mut envs: Vec<&str> = Vec::new();
    let mut variants: Vec<Option<&str>> = vec![None, Some(DEFAULT_VARIANT)];
    for m in models {
        if !envs.contains(&m.env.as_str()) {
            envs.push(&m.env);
        }
        if !variants.contains(&m.variant.as_deref()) {
            variants.push(m.variant.as_deref());
        }
    }
    let key = |m: &ModelReport| {
        let e = envs.iter().position(|e| *e == m.env).expect("listed");
        let v = variants.iter().position(|v| *v == m.variant.as_deref()).expect("listed");
        (e, m.algo, v)
    };
    let mut keys: Vec<(usize, Algo, usize)> = models.iter().map(key).collect();
    keys.sort();
    keys.dedup();
    keys.into_iter().map(|k| row(&models.iter().filter(|m| key(m) == k).collect::<Vec<_>>())).collect()
}

/// The row of one group (not empty; one env, algo and variant).
fn row(group: &[&ModelReport]) -> ComparisonRow {
    let (env, algo, variant) = (group[0].env.as_str(), group[0].algo, group[0].variant.clone());
    let protos: Vec<_> = group.iter().filter_map(|m| m.protosac.as_ref()).collect();
    let all_returns: Vec<f64> = group.iter().flat_map(|m| m.evaluation.returns.iter().copied()).collect();
    let fid = |f: fn(&super::ProtoSection) -> f64| agg(protos.iter().map(|p| f(p)));
    // The paper's numbers are for its own configuration only, not for an ablation.
    let p = paper::for_env(env).filter(|_| is_default_variant(variant.as_deref()));
    ComparisonRow {
        env: env.into(),
        algo,
        variant,
        models: group.iter().map(|m| m.id.clone()).collect(),
        seeds: group.iter().map(|m| m.seed).collect(),
        steps: group.iter().map(|m| m.step).collect(),
        return_across_seeds: MeanStd::of(&group.iter().map(|m| m.evaluation.mean).collect::<Vec<_>>()),
        return_episodes: MeanStd::of(&all_returns),
        fidelity_across_seeds: fid(|p| p.fidelity.fidelity.mean),
        fidelity_states: pooled(
            &protos
                .iter()
                .map(|p| (p.fidelity.n_states, p.fidelity.fidelity.mean, p.fidelity.fidelity.std))
                .collect::<Vec<_>>(),
        ),
        deletion_auc: fid(|p| p.fidelity.deletion.auc),
        deletion_auc_random: fid(|p| p.fidelity.deletion_random.auc),
        insertion_auc: fid(|p| p.fidelity.insertion.auc),
        insertion_auc_random: fid(|p| p.fidelity.insertion_random.auc),
        gap_k1: agg(protos
            .iter()
            .filter_map(|p| p.fidelity.top_bottom.iter().find(|g| g.k == 1))
            .map(|g| g.gap)),
        smallest_kept_95: agg(protos
            .iter()
            .filter_map(|p| p.pruning.as_ref()?.smallest_kept_95)
            .map(|k| k as f64)),
        randomization_passed: (!protos.is_empty())
            .then(|| protos.iter().filter(|p| p.fidelity.randomization.passed).count()),
        n_prototypes: group.iter().map(|m| m.n_prototypes).collect(),
        paper_return: p.as_ref().and_then(|p| p.return_of(algo)),
        paper_fidelity: p.as_ref().and_then(|p| p.fidelity_of(algo)),
        paper_prototypes_sufficient: p
            .as_ref()
            .filter(|_| algo == Algo::ProtoSac)
            .and_then(|p| p.prototypes_sufficient),
    }
}

impl ComparisonRow {
    /// The steps column: one value, or the range across the group.
    pub fn steps_cell(&self) -> String {
        let (lo, hi) = (self.steps.iter().min().unwrap_or(&0), self.steps.iter().max().unwrap_or(&0));
        if lo == hi {
            lo.to_string()
        } else {
            format!("{lo}–{hi}")
        }
    }

    /// The numeric cells after env, algo, models and steps, in the table's column order
    /// (HTML and Markdown show the same values).
    pub fn value_cells(&self) -> Vec<String> {
        use super::{fmt_across, fmt_ms, opt_ms};
        let n = self.models.len();
        let pair = |a: &Option<MeanStd>, b: &Option<MeanStd>| match (a, b) {
            (Some(_), Some(_)) => {
                format!("{} ({})", fmt_across(a.as_ref(), n, 4), fmt_across(b.as_ref(), n, 4))
            }
            _ => "—".into(),
        };
        vec![
            fmt_across(Some(&self.return_across_seeds), n, 2),
            fmt_ms(&self.return_episodes, 2),
            opt_ms(&self.paper_return, 2),
            fmt_across(self.fidelity_across_seeds.as_ref(), n, 4),
            opt_ms(&self.fidelity_states, 4),
            opt_ms(&self.paper_fidelity, 3),
            pair(&self.deletion_auc, &self.deletion_auc_random),
            pair(&self.insertion_auc, &self.insertion_auc_random),
            fmt_across(self.gap_k1.as_ref(), n, 4),
            fmt_across(self.smallest_kept_95.as_ref(), n, 1),
            self.paper_prototypes_sufficient.map(|k| k.to_string()).unwrap_or_else(|| "—".into()),
            self.randomization_passed.map(|k| format!("{k} of {n}")).unwrap_or_else(|| "—".into()),
        ]
    }
}

/// The paper's Table 5 for one env: training time of ProtoSAC against SAC, from the runs'
/// own `config.train_seconds` (evaluations during training left out), beside the paper's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainingTimeRow {
    pub env: String,
    /// Minutes, mean ± std across the models (seeds) that record their training time.
    pub sac_minutes: Option<MeanStd>,
    pub protosac_minutes: Option<MeanStd>,
    pub sac_models: usize,
    pub protosac_models: usize,
    /// Mean ProtoSAC minutes over mean SAC minutes.
    pub ratio: Option<f64>,
    /// Env steps of the timed runs (a range when they differ).
    pub steps: String,
    /// The CPUs the timed runs trained on (distinct, as the checkpoints name them).
    pub cpus: Vec<String>,
    /// Table 5, on its own machine ([`paper::TABLE5_MACHINE`]) and Table 4's timesteps.
    pub paper_sac_minutes: Option<f64>,
    pub paper_protosac_minutes: Option<f64>,
    pub paper_ratio: Option<f64>,
}

/// One row per env that has a timed SAC or ProtoSAC model (a sweep's ablations left out: Table 5
/// compares the paper's two configurations). Only a run's latest checkpoint
/// counts (not its `best.safetensors`, whose time stops at the best step, nor a model listed
/// twice): per (env, algo, seed) the timed model with the most steps.
pub fn training_times(models: &[ModelReport]) -> Vec<TrainingTimeRow> {
    let mut runs: Vec<&ModelReport> = Vec::new();
    for m in models {
        let timed = matches!(m.algo, Algo::Sac | Algo::ProtoSac)
            && m.train_seconds.is_some()
            && !m.is_best()
            && is_default_variant(m.variant.as_deref());
        if !timed {
            continue;
        }
        match runs.iter_mut().find(|r| r.env == m.env && r.algo == m.algo && r.seed == m.seed) {
            Some(r) if r.step < m.step => *r = m,
            Some(_) => {}
            None => runs.push(m),
        }
    }
    let mut envs: Vec<&str> = Vec::new();
    for m in &runs {
        if !envs.contains(&m.env.as_str()) {
            envs.push(&m.env);
        }
    }
    envs.into_iter()
        .map(|env| {
            let timed = |algo: Algo| -> Vec<&ModelReport> {
                runs.iter().copied().filter(|m| m.env == env && m.algo == algo).collect()
            };
            let (sac, proto) = (timed(Algo::Sac), timed(Algo::ProtoSac));
            let minutes =
                |g: &[&ModelReport]| agg(g.iter().filter_map(|m| m.train_seconds).map(|s| s / 60.0));
            let (sm, pm) = (minutes(&sac), minutes(&proto));
            let mut steps: Vec<u64> = sac.iter().chain(&proto).map(|m| m.step).collect();
            steps.sort_unstable();
            steps.dedup();
            let mut cpus: Vec<String> =
                sac.iter().chain(&proto).filter_map(|m| m.train_cpu.clone()).collect();
            cpus.sort();
            cpus.dedup();
            let p = paper::training_minutes(env);
            TrainingTimeRow {
                env: env.into(),
                ratio: sm.zip(pm).map(|(s, p)| p.mean / s.mean),
                sac_minutes: sm,
                protosac_minutes: pm,
                sac_models: sac.len(),
                protosac_models: proto.len(),
                steps: match (steps.first(), steps.last()) {
                    (Some(a), Some(b)) if a != b => format!("{a}–{b}"),
                    (Some(a), _) => a.to_string(),
                    _ => "—".into(),
                },
                cpus,
                paper_sac_minutes: p.map(|p| p.0),
                paper_protosac_minutes: p.map(|p| p.1),
                paper_ratio: p.map(|p| p.1 / p.0),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pooled_equals_the_statistics_of_the_union() {
        let a = [1.0, 2.0, 4.0];
        let b = [3.0, 7.0];
        let (ma, mb) = (MeanStd::of(&a), MeanStd::of(&b));
        let all: Vec<f64> = a.iter().chain(&b).copied().collect();
        let want = MeanStd::of(&all);
        let got = pooled(&[(3, ma.mean, ma.std), (2, mb.mean, mb.std)]).unwrap();
        assert!((got.mean - want.mean).abs() < 1e-12 && (got.std - want.std).abs() < 1e-12);
        assert_eq!(pooled(&[]), None);
        assert_eq!(pooled(&[(3, ma.mean, ma.std)]), Some(ma));
    }
}
