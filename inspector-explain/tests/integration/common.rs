//! Helpers of the torch-free crate's integration tests: the trained fixtures, and a tiny
//! ProtoSAC checkpoint written from known numbers so that every metric has an answer that can
//! be derived by hand.
//!
//! The tiny model (MountainCarContinuous-v0, 2 observations, 1 action, ε = 0.5):
//! - f_s is one ReLU layer with W = 0 and b = 0, so z = (0, 0) in every state: every visited
//!   state has the same similarities, and a metric's mean over states is its value at one
//!   state (std 0);
//! - prototypes p = (1, 0), (0, 1), (−1, 0), each at distance d = 1 from z, so every
//!   sim_i = ln((d + 1)/(d + ε)) = ln(4/3) (eq. 8);
//! - τ = (1, 2, 3): P_i ∝ exp(τ_i ln(4/3)) = (4/3)^τ_i ∝ (9, 12, 16), so P = (9, 12, 16)/37
//!   (eq. 10), and over a kept subset the same numbers renormalised;
//! - μ is the test's choice, σ = 1 (unused by the deterministic action tanh(Σ P_i μ_i)).

use inspector_explain::Model;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// A checkpoint of tests/fixtures/models.
pub fn fixture_model(file: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/models").join(file)
}

/// P of the tiny model, in exact fractions: (9, 12, 16)/37.
pub const WEIGHTS: [f64; 3] = [9.0, 12.0, 16.0];

/// μ_z = Σ P_i μ_i over the prototypes in `kept`, P renormalised over them (eq. 10–11); 0 with
/// none kept. The tests compute every expected mean with this and say the fraction beside it.
pub fn mixture_mean(mu: [f64; 3], kept: &[usize]) -> f64 {
    let total: f64 = kept.iter().map(|&i| WEIGHTS[i]).sum();
    if kept.is_empty() {
        return 0.0;
    }
    kept.iter().map(|&i| WEIGHTS[i] * mu[i]).sum::<f64>() / total
}

/// Writes the tiny ProtoSAC model with per-prototype means `mu` into `dir` and loads it. The
/// config is the trained fixture's with the spaces, architecture and ε of the tiny model, so
/// that it stays a complete checkpoint config.
pub fn tiny_mixture(dir: &Path, mu: [f32; 3]) -> Model {
    let path = dir.join("tiny.safetensors");
    let bytes = std::fs::read(fixture_model("pendulum-protosac-seed0.safetensors")).unwrap();
    let fixture = Path::new("pendulum-protosac-seed0.safetensors");
    let mut config = inspector_explain::model_file::read_config_json(fixture, &bytes).unwrap();
    config["env_id"] = "MountainCarContinuous-v0".into();
    config["observation_space"] = serde_json::json!({"low": [-1.2, -0.07], "high": [0.6, 0.07]});
    config["action_space"] = serde_json::json!({"low": [-1.0], "high": [1.0]});
    let arch = &mut config["architecture"];
    arch["encoder"] = serde_json::json!([{"input": 2, "output": 2, "activation": "relu"}]);
    arch["n_prototypes"] = 3.into();
    arch["latent_dim"] = 2.into();
    config["sim_eps"] = 0.5.into();
    let proto = &mut config["protosac"];
    proto["n_prototypes"] = 3.into();
    proto["encoder_arch"] = serde_json::json!([]);
    proto["latent_dim"] = 2.into();
    proto["sim_eps"] = 0.5.into();

    let tensors: Vec<(&str, Vec<usize>, Vec<f32>)> = vec![
        ("encoder.0.weight", vec![2, 2], vec![0.0; 4]),
        ("encoder.0.bias", vec![2], vec![0.0; 2]),
        ("actor.prototypes", vec![3, 2], vec![1.0, 0.0, 0.0, 1.0, -1.0, 0.0]),
        ("actor.tau", vec![3], vec![1.0, 2.0, 3.0]),
        ("actor.mu", vec![3, 1], mu.to_vec()),
        ("actor.sigma", vec![3, 1], vec![1.0; 3]),
    ];
    write_checkpoint(&path, &config, &tensors);
    Model::load(&path).unwrap_or_else(|e| panic!("the tiny model does not load: {e}"))
}

/// A safetensors file with `config` as `__metadata__.config` and f32 `tensors`.
fn write_checkpoint(path: &Path, config: &serde_json::Value, tensors: &[(&str, Vec<usize>, Vec<f32>)]) {
    use safetensors::tensor::{Dtype, TensorView};
    let bytes: Vec<Vec<u8>> =
        tensors.iter().map(|(_, _, v)| v.iter().flat_map(|x| x.to_le_bytes()).collect()).collect();
    let views: Vec<(&str, TensorView)> = tensors
        .iter()
        .zip(&bytes)
        .map(|((name, shape, _), b)| (*name, TensorView::new(Dtype::F32, shape.clone(), b).unwrap()))
        .collect();
    let meta = HashMap::from([("config".to_string(), config.to_string())]);
    std::fs::write(path, safetensors::serialize(views, &Some(meta)).unwrap()).unwrap();
}

/// |a − b| ≤ tol.
pub fn close(a: f64, b: f64, tol: f64, what: &str) {
    assert!((a - b).abs() <= tol, "{what}: {a} vs {b} (expected)");
}

/// MountainCarContinuous-v0's return of an episode that holds the action `a` for all its 999
/// steps without reaching the goal: Σ −0.1·a². (A constant push cannot reach the goal from the
/// valley: the work it adds up to x = 0.45 is less than the climb; an episode that got there
/// would add 100 and fail the test.)
pub fn mountain_car_return(a: f64) -> f64 {
    -0.1 * a * a * 999.0
}
