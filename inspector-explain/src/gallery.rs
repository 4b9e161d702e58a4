//! The prototype gallery: each prototype's τ, Gaussian, action mode, the real state it was set
//! from (with its image) and its drift from the nearest real state, sorted by τ.

use crate::error::{ExplainError, Result};
use crate::model::{Model, ProtoNet};
use serde::{Deserialize, Serialize};

/// One prototype as the gallery shows it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PrototypeCard {
    pub index: usize,
    pub tau: f32,
    pub mu: Vec<f32>,
    pub sigma: Vec<f32>,
    /// tanh(μ_i) in env units.
    pub action_mode: Vec<f32>,
    /// The observation the prototype was set from (null if it never was).
    pub source_state: Option<Vec<f32>>,
    pub source_step: Option<u64>,
    /// ‖p_i − f_s(nearest real state)‖₂ when the checkpoint was written.
    pub drift: Option<f32>,
    /// The real state nearest to p_i in latent space.
    pub nearest_state: Option<Vec<f32>>,
}

fn finite_row(rows: &Option<Vec<f32>>, i: usize, dim: usize) -> Option<Vec<f32>> {
    let row = &rows.as_ref()?[i * dim..(i + 1) * dim];
    row.iter().all(|v| v.is_finite()).then(|| row.to_vec())
}

/// Prototype indices by τ descending (index on ties).
pub fn by_tau(net: &ProtoNet) -> Vec<usize> {
    let mut order: Vec<usize> = (0..net.n).collect();
    order.sort_by(|&i, &j| net.tau[j].total_cmp(&net.tau[i]).then(i.cmp(&j)));
    order
}

pub fn card(model: &Model, net: &ProtoNet, i: usize) -> PrototypeCard {
    let od = model.obs_dim();
    let mu = net.mu_of(i).to_vec();
    let mode: Vec<f32> = mu.iter().map(|m| m.tanh()).collect();
    let source_state = finite_row(&net.source_states, i, od);
    PrototypeCard {
        index: i,
        tau: net.tau[i],
        action_mode: model.info.action_space.unscale(&mode),
        sigma: net.sigma_of(i).to_vec(),
        mu,
        source_step: source_state.as_ref().and(net.source_steps.as_ref()).map(|s| s[i] as u64),
        source_state,
        drift: net.drift.as_ref().map(|d| d[i]).filter(|d| d.is_finite()),
        nearest_state: finite_row(&net.nearest_states, i, od),
    }
}

/// The `top` prototypes by τ (all when `None`).
pub fn gallery(model: &Model, top: Option<usize>) -> Result<Vec<PrototypeCard>> {
    let net = model
        .proto()
        .ok_or_else(|| ExplainError::invalid(format!("a {} model has no prototypes", model.info.algo)))?;
    let mut order = by_tau(net);
    order.truncate(top.unwrap_or(net.n));
    Ok(order.into_iter().map(|i| card(model, net, i)).collect())
}

/// Checks a prototype index against the model.
pub fn check_index(model: &Model, i: usize) -> Result<&ProtoNet> {
    let net = model
        .proto()
        .ok_or_else(|| ExplainError::invalid(format!("a {} model has no prototypes", model.info.algo)))?;
    if i >= net.n {
        return Err(ExplainError::invalid(format!(
            "prototype index {i} is out of range: the model has {}",
            net.n
        )));
    }
    Ok(net)
}

/// A PNG of the state prototype `i` stands for: its source state, else the nearest real
/// state; `None` when the checkpoint has neither.
pub fn state_png(model: &Model, i: usize) -> Result<Option<Vec<u8>>> {
    let net = check_index(model, i)?;
    let od = model.obs_dim();
    let Some(state) =
        finite_row(&net.source_states, i, od).or_else(|| finite_row(&net.nearest_states, i, od))
    else {
        return Ok(None);
    };
    // A frame is its own image; other states are rendered by their env.
    let img = match model.image_encoder() {
        Some(spec) => spec.frame_to_rgb(&state),
        None => inspector_envs::make_env(&model.info.env_id)?.render_obs(&state)?,
    };
    img.try_to_png().map(Some).map_err(|e| ExplainError::invalid(format!("encoding PNG: {e}")))
}
