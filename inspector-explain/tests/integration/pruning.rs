//! The pruning sweep (`inspector_explain::pruning`, paper Figure 5) against returns derived by
//! hand on the tiny model of `common`: its action is the same in every state, so each pruned
//! model's MountainCar return is 999 × −0.1·a².

use crate::common::{close, mixture_mean, mountain_car_return, tiny_mixture};
use inspector_explain::pruning::{pruning_sweep, KEEP_FRACTION};
use std::sync::atomic::AtomicBool;
use std::sync::Mutex;

/// μ = (1/7, −1, 1): μ_0 is the mean of the other two, so removing prototype 0 (the least
/// important, τ = 1) leaves the action exactly as it was.
const MU: [f64; 3] = [1.0 / 7.0, -1.0, 1.0];

#[test]
fn pruning_returns_of_the_tiny_model() {
    let dir = tempfile::tempdir().unwrap();
    let model = tiny_mixture(dir.path(), MU.map(|m| m as f32));
    let progress = Mutex::new(Vec::new());
    let record = |done: usize, total: usize| progress.lock().unwrap().push((done, total));
    let sweep = pruning_sweep(&model, 2, 3, None, &record, &AtomicBool::new(false)).unwrap();

    // Removal order: τ ascending, 0, 1, 2; ks default to 0 … N − 1.
    assert_eq!((sweep.episodes, sweep.seed, sweep.n_prototypes), (2, 3, 3));
    assert_eq!(sweep.removal_order, [0, 1, 2]);
    // k = 0: (9/7 − 12 + 16)/37 = (37/7)/37 = 1/7; k = 1, kept {1, 2}: (−12 + 16)/28 = 1/7;
    // k = 2, kept {2}: 1.
    let means: [(usize, f64); 3] = [(0, 1.0 / 7.0), (1, 1.0 / 7.0), (2, 1.0)];
    close(mixture_mean(MU, &[0, 1, 2]), 1.0 / 7.0, 1e-15, "μ_z");
    close(mixture_mean(MU, &[1, 2]), 1.0 / 7.0, 1e-15, "μ of {1, 2}");
    assert_eq!(sweep.points.len(), means.len(), "one point per k");
    for (p, (k, m)) in sweep.points.iter().zip(means) {
        assert_eq!((p.removed, p.kept), (k, 3 - k));
        let want = mountain_car_return(m.tanh());
        close(p.mean, want, 1e-5 * want.abs(), &format!("return with {k} removed"));
        close(p.std, 0.0, 1e-9, &format!("std with {k} removed"));
    }
    // R0 = 999·−0.1·tanh(1/7)² ≈ −2.02; the floor is R0 − 0.05·|R0|. k = 1 returns R0 (keeps
    // it); k = 2 returns 999·−0.1·tanh(1)² ≈ −58 (loses it): 2 prototypes suffice.
    assert_eq!(KEEP_FRACTION, 0.95);
    assert_eq!(sweep.smallest_kept_95, Some(2));
    // Progress: once per k, ending at (3, 3).
    let seen = progress.into_inner().unwrap();
    assert_eq!(seen.len(), 3, "{seen:?}");
    assert_eq!(seen.iter().map(|s| s.0).max(), Some(3));
    assert!(seen.iter().all(|s| s.1 == 3), "{seen:?}");

    // Given ks (unsorted, repeated) give the same points for those ks.
    let some = pruning_sweep(&model, 2, 3, Some(&[2, 0, 2]), &|_, _| {}, &AtomicBool::new(false)).unwrap();
    assert_eq!(some.points, [sweep.points[0].clone(), sweep.points[2].clone()]);
    // k = N would remove everything; a cancelled sweep is an error.
    assert!(pruning_sweep(&model, 2, 3, Some(&[3]), &|_, _| {}, &AtomicBool::new(false)).is_err());
    assert!(pruning_sweep(&model, 2, 3, None, &|_, _| {}, &AtomicBool::new(true)).is_err());
}
