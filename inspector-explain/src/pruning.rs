//! The pruning sweep (paper Figure 5): remove the k least important prototypes and evaluate the
//! deterministic return; k = 0 … N−1 or given ks. ProtoSAC: the k smallest τ, eq. 10
//! renormalised over the rest. Shared-PW-Net: the k smallest columns ‖W_{·i}‖₂ of eq. 9's
//! prediction layer, their terms dropped ([`crate::model::ProtoNet::importance`]). Each k runs
//! its E episodes as one batch; ks run in parallel on a rayon pool of its own (`sweep_pool`).

use crate::error::{ExplainError, Result};
use crate::evaluate::evaluate;
use crate::model::{Masked, Model};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::OnceLock;

/// The most episodes per k one sweep may run (the server's documented limit).
pub const MAX_EPISODES: usize = 100;
/// A pruned model "keeps" the return when it loses at most this fraction of |full return|.
pub const KEEP_FRACTION: f64 = 0.95;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PruningPoint {
    /// Prototypes removed (the k least important: smallest τ, or smallest ‖W_{·i}‖₂).
    pub removed: usize,
    pub kept: usize,
    pub mean: f64,
    pub std: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PruningSweep {
    pub episodes: usize,
    pub seed: u64,
    pub n_prototypes: usize,
    /// Prototype indices in the order they are removed (importance ascending, index on ties).
    pub removal_order: Vec<usize>,
    /// By `removed`, ascending.
    pub points: Vec<PruningPoint>,
    /// The smallest number of kept prototypes from which on every swept point keeps the return
    /// ≥ R₀ − (1 − 0.95)·|R₀|, R₀ the return with all of them (see [`smallest_kept`]; null when
    /// k = 0 was not swept).
    pub smallest_kept_95: Option<usize>,
}

/// The start of the passing tail: walking from all prototypes (k = 0) towards fewer, the
/// smallest `kept` before the first point whose return falls below R₀ − (1 − fraction)·|R₀|.
/// (The smallest passing point alone could name a count that a larger count fails on a bumpy
/// curve.) `points` sorted by `removed`; `None` without the k = 0 point.
pub fn smallest_kept(points: &[PruningPoint], fraction: f64) -> Option<usize> {
    let full = points.first().filter(|p| p.removed == 0)?;
    let floor = full.mean - (1.0 - fraction) * full.mean.abs();
    let mut kept = full.kept;
    for p in points {
        if p.mean < floor {
            break;
        }
        kept = p.kept;
    }
    Some(kept)
}

/// Which prototypes remain after removing the first `k` of `order`.
pub fn keep_mask(order: &[usize], k: usize) -> Vec<bool> {
    let mut keep = vec![true; order.len()];
    for &i in &order[..k] {
        keep[i] = false;
    }
    keep
}

/// Runs the sweep. `ks` defaults to 0 … N−1; `progress(done, total)` is called after each k;
/// setting `cancel` stops it early with an error.
pub fn pruning_sweep(
    model: &Model,
    episodes: usize,
    seed: u64,
    ks: Option<&[usize]>,
    progress: &(dyn Fn(usize, usize) + Sync),
    cancel: &AtomicBool,
) -> Result<PruningSweep> {
    let net = model.require_proto("pruning")?;
    crate::evaluate::check_episodes(episodes, MAX_EPISODES)?;
    let n = net.n;
    let mut ks: Vec<usize> = ks.map(|k| k.to_vec()).unwrap_or_else(|| (0..n).collect());
    ks.sort_unstable();
    ks.dedup();
    if ks.is_empty() {
        return Err(ExplainError::invalid("ks is empty"));
    }
    if let Some(&k) = ks.iter().find(|&&k| k >= n) {
        return Err(ExplainError::invalid(format!(
            "k = {k} would remove every prototype; ks must be in 0..{n}"
        )));
    }
    let importance = net.importance();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&i, &j| importance[i].total_cmp(&importance[j]).then(i.cmp(&j)));

    let cancelled = || ExplainError::invalid("the pruning sweep was cancelled");
    let done = AtomicUsize::new(0);
    // Every k evaluates the same episodes from the same seed, independently of the others, so
    // a point does not depend on which thread runs it or when; collect keeps the order of `ks`.
    let point = |&k: &usize| -> Result<PruningPoint> {
        if cancel.load(Ordering::Relaxed) {
            return Err(cancelled());
        }
        let keep = keep_mask(&order, k);
        let policy = Masked { net, keep: &keep, obs_dim: model.obs_dim() };
        let e = evaluate(&policy, &model.info.env_id, episodes, seed)?;
        progress(done.fetch_add(1, Ordering::Relaxed) + 1, ks.len());
        Ok(PruningPoint { removed: k, kept: n - k, mean: e.mean, std: e.std })
    };
    let points: Result<Vec<PruningPoint>> = match sweep_pool() {
        Some(pool) => pool.install(|| ks.par_iter().map(point).collect()),
        None => ks.iter().map(point).collect(),
    };
    if cancel.load(Ordering::Relaxed) {
        return Err(cancelled());
    }
    let points = points?;
    let smallest_kept_95 = smallest_kept(&points, KEEP_FRACTION);
    Ok(PruningSweep { episodes, seed, n_prototypes: n, removal_order: order, points, smallest_kept_95 })
}

/// The pool every sweep runs its ks on: one thread per core, built on the first sweep and kept
/// (`None` if its threads cannot be started: the sweep then runs its ks one after another).
///
/// Its own pool, not rayon's global one, so that nothing else that uses rayon queues behind a
/// k's evaluation (seconds each). In the server, request handling such as `/explain` runs on
/// tokio's workers, never on this pool, so a request never waits for a k to finish: it shares
/// the cores with the sweep through the OS scheduler, which delays it by scheduling latency
/// (milliseconds), and one sweep runs at a time (`server/src/jobs.rs`, `MAX_RUNNING`).
/// One thread per core, as the hand-written pool before it had: one core fewer would leave a
/// core to requests but halve a sweep on a 2-core machine, where `protosac report` runs nothing
/// else beside it.
fn sweep_pool() -> Option<&'static rayon::ThreadPool> {
    static POOL: OnceLock<Option<rayon::ThreadPool>> = OnceLock::new();
    POOL.get_or_init(|| {
        let threads = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("pruning-{i}"))
            .build()
            .ok()
    })
    .as_ref()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn curve(means: &[f64]) -> Vec<PruningPoint> {
        let n = means.len();
        means
            .iter()
            .enumerate()
            .map(|(k, &mean)| PruningPoint { removed: k, kept: n - k, mean, std: 0.0 })
            .collect()
    }

    #[test]
    fn smallest_kept_is_the_start_of_the_passing_tail() {
        // R0 = -100: floor -105. Kept 5 dips below, kept 3 passes again: the answer is 6.
        let c = curve(&[-100.0, -101.0, -104.0, -106.0, -103.0, -300.0, -400.0, -500.0]);
        assert_eq!(smallest_kept(&c, 0.95), Some(6));
        // Positive returns: floor 95 for R0 = 100.
        assert_eq!(smallest_kept(&curve(&[100.0, 99.0, 96.0, 94.0]), 0.95), Some(2));
        // Everything passes: down to the last point.
        assert_eq!(smallest_kept(&curve(&[-10.0, -10.0, -10.0]), 0.95), Some(1));
        // Without k = 0 there is no reference.
        assert_eq!(smallest_kept(&curve(&[-10.0, -10.0])[1..], 0.95), None);
    }
}
