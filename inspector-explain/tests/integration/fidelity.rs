//! The fidelity report (`inspector_explain::fidelity`) against values derived by hand on the
//! tiny model of `common` (constant latent, P = (9, 12, 16)/37), and the randomisation check
//! on a trained fixture.

use crate::common::{close, fixture_model, mixture_mean, mountain_car_return, tiny_mixture, WEIGHTS};
use inspector_explain::fidelity::{fidelity, RANDOMIZATION_MIN_TV};
use inspector_explain::Model;

/// μ of the tiny model in this file: μ = (1, −1, 1/4).
const MU: [f64; 3] = [1.0, -1.0, 0.25];

/// The full model's mean: (9·1 − 12·1 + 16/4)/37 = 1/37.
fn full_mean() -> f64 {
    mixture_mean(MU, &[0, 1, 2])
}

/// The squared deviation from the full action of an action tanh(m) (normalised units).
fn dev(m: f64) -> f64 {
    (full_mean().tanh() - m.tanh()).powi(2)
}

/// Area under a curve over x = k/N by trapezoids.
fn trapezoids(ys: &[f64]) -> f64 {
    ys.windows(2).map(|w| 0.5 * (w[0] + w[1])).sum::<f64>() / (ys.len() - 1) as f64
}

/// Mean and population std of equally likely values.
fn uniform(xs: &[f64]) -> (f64, f64) {
    let m = xs.iter().sum::<f64>() / xs.len() as f64;
    (m, (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / xs.len() as f64).sqrt())
}

#[test]
fn fidelity_curves_and_gaps_of_the_tiny_model() {
    let dir = tempfile::tempdir().unwrap();
    let model = tiny_mixture(dir.path(), MU.map(|m| m as f32));
    let episodes = 2;
    let r = fidelity(&model, episodes, 7).unwrap();
    let tol = 1e-6;
    close(full_mean(), 1.0 / 37.0, 1e-15, "μ_z");

    // 999 steps per episode (no goal: the returns below say so), 3 prototypes.
    assert_eq!((r.episodes, r.seed, r.n_states, r.n_prototypes), (episodes, 7, 999 * episodes, 3));
    let full_return = mountain_car_return(full_mean().tanh());
    close(r.return_.mean, full_return, 1e-5 * full_return.abs(), "return");
    close(r.return_.std, 0.0, 1e-9, "return std");

    // The paper's metric: the most active prototype is 2 (P = 16/37); without it P over {0, 1}
    // is (9, 12)/21 and μ = (9 − 12)/21 = −1/7. Every state is the same state: std 0.
    close(mixture_mean(MU, &[0, 1]), -1.0 / 7.0, 1e-15, "μ without 2");
    close(r.fidelity.mean, dev(-1.0 / 7.0), tol, "fidelity");
    close(r.fidelity.std, 0.0, tol, "fidelity std");

    // Deletion by weight, heaviest first (2, 1, 0): kept {0, 1, 2} → 1/37, {0, 1} → −1/7,
    // {0} → 1, none → 0 (the policy with no prototypes acts 0).
    let deletion = [0.0, dev(-1.0 / 7.0), dev(1.0), dev(0.0)];
    // Insertion, heaviest first: none → 0, {2} → 1/4, {1, 2} → (−12 + 16/4)/28 = −2/7, all.
    close(mixture_mean(MU, &[1, 2]), -2.0 / 7.0, 1e-15, "μ of {1, 2}");
    let insertion = [dev(0.0), dev(0.25), dev(-2.0 / 7.0), 0.0];
    for (curve, want, what) in [(&r.deletion, &deletion, "deletion"), (&r.insertion, &insertion, "insertion")]
    {
        assert_eq!(curve.k, [0, 1, 2, 3], "{what}: k");
        assert_eq!(curve.deviation.len(), want.len(), "{what}: points");
        for (k, (got, want)) in curve.deviation.iter().zip(want).enumerate() {
            close(*got, *want, tol, &format!("{what}[{k}]"));
        }
        close(curve.auc, trapezoids(want), tol, &format!("{what} AUC"));
    }

    // Top-k vs bottom-k at k = 1, 2 (the ks below N = 3). Lightest first is 0, 1, 2: removing
    // 0 keeps {1, 2} → −2/7, removing 0 and 1 keeps {2} → 1/4.
    let want = [(1, dev(-1.0 / 7.0), dev(-2.0 / 7.0)), (2, dev(1.0), dev(0.25))];
    assert_eq!(r.top_bottom.len(), want.len(), "top/bottom ks");
    for (g, (k, top, bottom)) in r.top_bottom.iter().zip(want) {
        assert_eq!(g.k, k);
        close(g.remove_top, top, tol, &format!("remove top {k}"));
        close(g.remove_bottom, bottom, tol, &format!("remove bottom {k}"));
        close(g.gap, top - bottom, tol, &format!("gap {k}"));
    }

    // Random orders, a fresh one per state: the first prototype removed (or the one kept) is
    // uniform over the three, and so is the pair. Removing one: 0 → {1, 2} → −2/7,
    // 1 → {0, 2} → (9 + 4)/25 = 13/25, 2 → {0, 1} → −1/7. Keeping one: 1, −1, 1/4. The ends do
    // not depend on the order. The middle points are means over n states of one of three
    // equally likely values: within 5 standard errors of their expectation.
    close(mixture_mean(MU, &[0, 2]), 13.0 / 25.0, 1e-15, "μ of {0, 2}");
    let remove_one = [dev(-2.0 / 7.0), dev(13.0 / 25.0), dev(-1.0 / 7.0)];
    let keep_one = [dev(1.0), dev(-1.0), dev(0.25)];
    let n = r.n_states as f64;
    for (curve, middle, ends, what) in [
        (&r.deletion_random, [remove_one, keep_one], [0.0, dev(0.0)], "random deletion"),
        (&r.insertion_random, [keep_one, remove_one], [dev(0.0), 0.0], "random insertion"),
    ] {
        assert_eq!(curve.k, [0, 1, 2, 3], "{what}: k");
        assert_eq!(curve.deviation.len(), 4, "{what}: points");
        close(curve.deviation[0], ends[0], tol, &format!("{what}[0]"));
        close(curve.deviation[3], ends[1], tol, &format!("{what}[3]"));
        for (k, values) in [(1, middle[0]), (2, middle[1])] {
            let (mean, std) = uniform(&values);
            close(curve.deviation[k], mean, 5.0 * std / n.sqrt(), &format!("{what}[{k}]"));
        }
        close(curve.auc, trapezoids(&curve.deviation), tol, &format!("{what} AUC"));
    }

    // Randomisation: τ permuted, so P'_i = W_perm(i)/37. Whatever permutation the seed drew,
    // the report is that permutation's total variation ½ Σ |P_i − P'_i|, whether the argmax
    // left prototype 2, and the deviation of tanh(Σ P'_i μ_i).
    let perms = [[0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]];
    let outcomes: Vec<(f64, f64, f64)> = perms
        .iter()
        .map(|p| {
            let tv = 0.5 * (0..3).map(|i| (WEIGHTS[i] - WEIGHTS[p[i]]).abs()).sum::<f64>() / 37.0;
            let changed = if p[2] == 2 { 0.0 } else { 1.0 };
            let mean = (0..3).map(|i| WEIGHTS[p[i]] * MU[i]).sum::<f64>() / 37.0;
            (tv, changed, dev(mean))
        })
        .collect();
    let rz = &r.randomization;
    let drawn = outcomes.iter().find(|(tv, changed, d)| {
        (rz.mean_weight_tv - tv).abs() < tol
            && rz.most_active_changed == *changed
            && (rz.action_deviation - d).abs() < tol
    });
    assert!(drawn.is_some(), "{rz:?} is no permutation's outcome: {outcomes:?}");
    assert_eq!(rz.min_tv, RANDOMIZATION_MIN_TV);
    assert_eq!(rz.passed, rz.mean_weight_tv >= RANDOMIZATION_MIN_TV, "{rz:?}");

    // The same seed gives the same report.
    assert_eq!(fidelity(&model, episodes, 7).unwrap(), r);
}

/// The randomisation sanity check passes on a trained ProtoSAC: shuffling τ across its
/// prototypes changes its explanations (P moves by ≥ 0.1 total variation on average).
#[test]
fn randomization_passes_on_the_trained_fixture() {
    let model = Model::load(&fixture_model("pendulum-protosac-seed0.safetensors")).unwrap();
    let r = fidelity(&model, 2, 0).unwrap();
    assert_eq!((r.n_states, r.n_prototypes), (400, 30));
    let rz = &r.randomization;
    assert!(rz.passed, "{rz:?}");
    assert!(rz.mean_weight_tv >= RANDOMIZATION_MIN_TV, "{rz:?}");
    for c in [&r.deletion, &r.insertion, &r.deletion_random, &r.insertion_random] {
        assert_eq!(c.k.len(), 31);
        assert_eq!(c.deviation.len(), 31);
    }
}
