//! Helpers shared by inspector-core's integration tests: the workspace's fixtures, closeness
//! checks, the options a saved agent's config needs, and one lock on torch's global generator.

use inspector_core::checkpoint::Algo;
use inspector_core::hyperparams::{ProtoHyperparams, SacHyperparams};
use inspector_core::train::TrainOptions;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};
use tch::Tensor;

/// A checkpoint of the workspace's tests/fixtures/models.
pub fn fixture_model(file: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/models").join(file)
}

/// Torch's global generator is one per process, and training seeds it (`tch::manual_seed`):
/// every test here takes this lock for its whole run, so that no test draws from a generator
/// another test has just seeded.
pub fn torch_rng() -> MutexGuard<'static, ()> {
    static TORCH_RNG: Mutex<()> = Mutex::new(());
    TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner())
}

/// Element-wise |a − b| ≤ tol, lengths equal.
pub fn close(a: &[f32], b: &[f32], tol: f32, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (k, (x, y)) in a.iter().zip(b).enumerate() {
        assert!((x - y).abs() <= tol, "{what}[{k}]: {x} vs {y}");
    }
}

/// A tensor's values, flattened.
pub fn values(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(t.detach().flatten(0, -1)).unwrap()
}

/// The options `checkpoint_config` needs to describe an `algo` agent on `env_id` saved in `dir`
/// (nothing is trained with them: 0 steps, no evaluation, no recording).
pub fn train_options(
    env_id: &str,
    algo: Algo,
    dir: &Path,
    hp: &SacHyperparams,
    proto: &ProtoHyperparams,
) -> TrainOptions {
    TrainOptions::new(env_id, algo, dir.into(), hp.clone(), proto.clone())
}
