//! Fidelity of prototype explanations over the states the deterministic policy visits: the
//! paper's metric (Table 3: the mean squared action deviation in [-1, 1] when the most active
//! prototype is removed, eq. 10 renormalised or its eq. 9 term dropped) and, beyond the paper,
//! deletion/insertion curves with random baselines, the top-k vs bottom-k gap and a
//! randomisation check (Adebayo et al. 2018). Definitions: docs/report.md, "Per model".

use crate::breakdown::{squared_deviation, without_most_active};
use crate::error::{ExplainError, Result};
use crate::evaluate::{evaluate_collect, mean_std};
use crate::model::{Model, ProtoNet, Similarities};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicBool, Ordering};

/// The most episodes one fidelity computation may run (the server's documented limit).
pub const MAX_EPISODES: usize = 200;
/// A randomised model "differs" when P moves by at least this much total variation on average.
pub const RANDOMIZATION_MIN_TV: f64 = 0.1;
/// How many visited states are scored between two looks at the cancellation flag: the
/// per-state curves are most of the cost (5 curves × N + 1 masked actions per state), and one
/// look per 64 states keeps it off the profile while a cancel takes effect within milliseconds.
const CANCEL_CHECK_STATES: usize = 64;

/// Mean ± std.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MeanStd {
    pub mean: f64,
    pub std: f64,
}

impl MeanStd {
    pub fn of(xs: &[f64]) -> Self {
        let (mean, std) = mean_std(xs);
        Self { mean, std }
    }
}

/// A curve over k = 0 … N prototypes removed (deletion) or kept (insertion): the mean squared
/// deviation from the full action, and its area over x = k / N ∈ [0, 1] (trapezoids).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Curve {
    pub k: Vec<usize>,
    pub deviation: Vec<f64>,
    pub auc: f64,
}

impl Curve {
    fn from_sums(sums: &[f64], n_states: usize) -> Self {
        let n = sums.len() - 1;
        let deviation: Vec<f64> = sums.iter().map(|s| s / n_states as f64).collect();
        let auc = deviation.windows(2).map(|w| 0.5 * (w[0] + w[1])).sum::<f64>() / n.max(1) as f64;
        Self { k: (0..=n).collect(), deviation, auc }
    }
}

/// Removing the k heaviest vs the k lightest prototypes of each state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TopBottomGap {
    pub k: usize,
    pub remove_top: f64,
    pub remove_bottom: f64,
    /// remove_top − remove_bottom: > 0 when the weights rank prototypes by influence.
    pub gap: f64,
}

/// The randomisation sanity check: explanations with τ (mixture) or the prototype ↔ W-column
/// pairing (linear) shuffled across prototypes ([`ProtoNet::permuted`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Randomization {
    /// Mean over states of ½ Σ_i |w_i − w'_i| of the explanation weights (P, or sim shares).
    pub mean_weight_tv: f64,
    /// Fraction of states whose most active prototype changes.
    pub most_active_changed: f64,
    /// Mean squared deviation of the randomised model's action from the real one.
    pub action_deviation: f64,
    /// `mean_weight_tv ≥ RANDOMIZATION_MIN_TV`.
    pub passed: bool,
    pub min_tv: f64,
}

/// Everything the fidelity endpoint and the report show.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FidelityReport {
    pub episodes: usize,
    pub seed: u64,
    pub n_states: usize,
    pub n_prototypes: usize,
    /// The deterministic return over the same episodes.
    #[serde(rename = "return")]
    pub return_: MeanStd,
    /// The paper's metric (Table 3): deviation without the most active prototype.
    pub fidelity: MeanStd,
    pub deletion: Curve,
    pub deletion_random: Curve,
    pub insertion: Curve,
    pub insertion_random: Curve,
    pub top_bottom: Vec<TopBottomGap>,
    pub randomization: Randomization,
}

/// The ks at which the top-k vs bottom-k gap is reported.
fn gap_ks(n: usize) -> Vec<usize> {
    [1, 2, 3, 5, 10, 20].into_iter().filter(|&k| k < n).collect()
}

/// Per-state sums of the deviation when the prototypes of `order` are removed one by one
/// (`remove = true`, k removed) or added one by one (`remove = false`, k kept).
fn accumulate_curve(
    net: &ProtoNet,
    sims: &Similarities,
    full: &[f32],
    order: &[usize],
    remove: bool,
    sums: &mut [f64],
) {
    let n = net.n;
    let mut keep = vec![remove; n];
    for k in 0..=n {
        if k > 0 {
            keep[order[k - 1]] = !remove;
        }
        let a = net.action(sims, Some(&keep));
        sums[k] += squared_deviation(full, &a) as f64;
    }
}

/// Computes the fidelity report of a prototype `model` over `episodes` deterministic episodes.
pub fn fidelity(model: &Model, episodes: usize, seed: u64) -> Result<FidelityReport> {
    fidelity_cancellable(model, episodes, seed, &AtomicBool::new(false))
}

/// [`fidelity`], stopping early with an error once `cancel` is set (looked at after the
/// episodes ran and every [`CANCEL_CHECK_STATES`] states of the scoring; the server sets it when
/// every request waiting on the computation has gone). The report is the same as [`fidelity`]'s.
pub fn fidelity_cancellable(
    model: &Model,
    episodes: usize,
    seed: u64,
    cancel: &AtomicBool,
) -> Result<FidelityReport> {
    let cancelled = || {
        if cancel.load(Ordering::Relaxed) {
            Err(ExplainError::invalid("the fidelity computation was cancelled"))
        } else {
            Ok(())
        }
    };
    let net = model.require_proto("fidelity")?;
    crate::evaluate::check_episodes(episodes, MAX_EPISODES)?;
    cancelled()?;
    let (eval, states) = evaluate_collect(model, &model.info.env_id, episodes, seed)?;
    cancelled()?;
    let od = model.obs_dim();
    let n = net.n;
    let n_states = states.len() / od;

    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut perm: Vec<usize> = (0..n).collect();
    perm.shuffle(&mut rng);
    let randomized = net.permuted(&perm);

    let mut fid = Vec::with_capacity(n_states);
    let (mut del, mut del_rand, mut ins, mut ins_rand, mut del_bottom) =
        (vec![0f64; n + 1], vec![0f64; n + 1], vec![0f64; n + 1], vec![0f64; n + 1], vec![0f64; n + 1]);
    let (mut tv_sum, mut changed, mut rand_dev) = (0f64, 0usize, 0f64);
    let mut random_order: Vec<usize> = (0..n).collect();
    for (i, s) in states.chunks_exact(od).enumerate() {
        if i % CANCEL_CHECK_STATES == 0 {
            cancelled()?;
        }
        let z = net.latent(s);
        let sims = net.similarities(&z);
        let out = net.output(&sims, None);
        let full: Vec<f32> = out.mean.iter().map(|m| m.tanh()).collect();
        let (top, _, dev) = without_most_active(net, &sims, &out.weights, &full);
        fid.push(dev as f64);

        let mut by_weight: Vec<usize> = (0..n).collect();
        by_weight.sort_by(|&i, &j| out.weights[j].total_cmp(&out.weights[i]).then(i.cmp(&j)));
        accumulate_curve(net, &sims, &full, &by_weight, true, &mut del);
        accumulate_curve(net, &sims, &full, &by_weight, false, &mut ins);
        let lightest_first: Vec<usize> = by_weight.iter().rev().copied().collect();
        accumulate_curve(net, &sims, &full, &lightest_first, true, &mut del_bottom);
        random_order.shuffle(&mut rng);
        accumulate_curve(net, &sims, &full, &random_order, true, &mut del_rand);
        accumulate_curve(net, &sims, &full, &random_order, false, &mut ins_rand);

        let out_r = randomized.output(&randomized.similarities(&z), None);
        tv_sum +=
            0.5 * out.weights.iter().zip(&out_r.weights).map(|(a, b)| (a - b).abs() as f64).sum::<f64>();
        if crate::breakdown::argmax(&out_r.weights) != top {
            changed += 1;
        }
        let a_r: Vec<f32> = out_r.mean.iter().map(|m| m.tanh()).collect();
        rand_dev += squared_deviation(&full, &a_r) as f64;
    }
    let deletion = Curve::from_sums(&del, n_states);
    let bottom = Curve::from_sums(&del_bottom, n_states);
    let top_bottom = gap_ks(n)
        .into_iter()
        .map(|k| TopBottomGap {
            k,
            remove_top: deletion.deviation[k],
            remove_bottom: bottom.deviation[k],
            gap: deletion.deviation[k] - bottom.deviation[k],
        })
        .collect();
    let mean_weight_tv = tv_sum / n_states as f64;
    Ok(FidelityReport {
        episodes,
        seed,
        n_states,
        n_prototypes: n,
        return_: MeanStd { mean: eval.mean, std: eval.std },
        fidelity: MeanStd::of(&fid),
        deletion,
        deletion_random: Curve::from_sums(&del_rand, n_states),
        insertion: Curve::from_sums(&ins, n_states),
        insertion_random: Curve::from_sums(&ins_rand, n_states),
        top_bottom,
        randomization: Randomization {
            mean_weight_tv,
            most_active_changed: changed as f64 / n_states as f64,
            action_deviation: rand_dev / n_states as f64,
            passed: mean_weight_tv >= RANDOMIZATION_MIN_TV,
            min_tv: RANDOMIZATION_MIN_TV,
        },
    })
}
