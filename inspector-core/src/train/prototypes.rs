//! Choosing prototype states (paper eq. 12) and the τ quantile rule of prototype replacement.
//!
//! Eq. 12 picks the state maximising 1 / sqrt(Σ_n sim(z_s, p_n) + ε), i.e. the one least similar
//! to the current set. Picks are greedy: each chosen latent joins the set before the next pick,
//! so two picks never take the same state, nor two copies of one state while others remain.

use crate::policy::proto_actor::ProtoActor;
use tch::{Kind, Tensor};

/// Greedy eq. 12: indices of `k` rows of `candidates` [M, H] least similar to `existing`
/// [E, H] (E may be 0; the first pick is then the first candidate, so shuffle the pool).
pub fn select_least_similar(
    actor: &ProtoActor,
    candidates: &Tensor,
    existing: Option<&Tensor>,
    k: usize,
) -> Vec<i64> {
    tch::no_grad(|| {
        let m = candidates.size()[0];
        let mut sim_sum = match existing {
            Some(e) if e.size()[0] > 0 => {
                actor.similarity(candidates, e).1.sum_dim_intlist(-1, false, Kind::Float)
            }
            _ => Tensor::zeros([m], (Kind::Float, candidates.device())),
        };
        let mut chosen = Vec::with_capacity(k);
        for _ in 0..k.min(m as usize) {
            // argmax 1/sqrt(S + ε) = argmin S, as sim ≥ 0.
            let j = sim_sum.argmin(0, false).int64_value(&[]);
            chosen.push(j);
            let picked = candidates.get(j).unsqueeze(0);
            sim_sum += actor.similarity(candidates, &picked).1.squeeze_dim(-1);
            // Taken: out of the running (earlier picks stay at +inf, as inf + sim = inf).
            let _ = sim_sum.get(j).fill_(f64::INFINITY);
        }
        chosen
    })
}

/// The q-quantile of `values` with linear interpolation (NumPy's default).
pub fn quantile(values: &[f64], q: f64) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(|a, b| a.total_cmp(b));
    let pos = q.clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

/// Indices whose τ falls strictly below the q-quantile of τ.
pub fn below_quantile(tau: &[f64], q: f64) -> (f64, Vec<usize>) {
    let threshold = quantile(tau, q);
    (threshold, tau.iter().enumerate().filter(|(_, &t)| t < threshold).map(|(i, _)| i).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{nn, Device};

    #[test]
    fn picks_least_similar_and_never_duplicates() {
        let vs = nn::VarStore::new(Device::Cpu);
        let actor = ProtoActor::new(&vs.root(), 2, 1, 1, 1e-4);
        // 1-D latents; the set holds 0.0. Candidates include duplicates of the far state.
        let candidates = Tensor::from_slice(&[0.1f32, 5.0, 5.0, 2.0, -3.0, 0.0]).view([6, 1]);
        let existing = Tensor::from_slice(&[0.0f32]).view([1, 1]);
        let picks = select_least_similar(&actor, &candidates, Some(&existing), 3);
        // Farthest from {0} is 5.0 (index 1); then, against {0, 5}, -3.0; then 2.0 (not the
        // duplicate 5.0 at index 2, which is maximally similar to the first pick).
        assert_eq!(picks, vec![1, 4, 3]);
        let all = select_least_similar(&actor, &candidates, Some(&existing), 6);
        let mut sorted = all.clone();
        sorted.sort();
        sorted.dedup();
        assert_eq!(sorted.len(), 6, "picks must be distinct: {all:?}");
        // Starting from an empty set the first candidate is taken, then the farthest from it.
        assert_eq!(select_least_similar(&actor, &candidates, None, 2), vec![0, 1]);
    }

    #[test]
    fn quantile_rule() {
        assert_eq!(quantile(&[3.0, 1.0, 2.0, 4.0], 0.5), 2.5);
        let (t, idx) = below_quantile(&[0.3, 0.9, 0.1, 0.5], 0.5);
        assert!((t - 0.4).abs() < 1e-12);
        assert_eq!(idx, vec![0, 2]);
    }
}
