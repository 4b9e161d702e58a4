//! The prototype gallery: each prototype's importance (τ, or its column norm ‖W_{·i}‖₂ in a
//! Shared-PW-Net), its Gaussian or its prediction-layer column, its action mode, the real
//! state it was set from (with its image) and its drift from the nearest real state, sorted by
//! importance.

use crate::breakdown::static_term;
use crate::error::{ExplainError, Result};
use crate::model::{Model, ProtoNet};
use serde::{Deserialize, Serialize};

/// One prototype as the gallery shows it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PrototypeCard {
    pub index: usize,
    /// τ_i (mixture) or ‖W_{·i}‖₂ (linear): what the gallery sorts by and pruning removes.
    pub importance: f32,
    /// The fields of [`crate::breakdown::PrototypeTerm`] of the same names: τ, μ, σ (null
    /// under gSDE, where the σ_i are not what the agent samples from), action mode (mixture);
    /// W's column (linear).
    pub tau: Option<f32>,
    pub mu: Option<Vec<f32>>,
    pub sigma: Option<Vec<f32>>,
    pub action_mode: Option<Vec<f32>>,
    pub prediction_weight: Option<Vec<f32>>,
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

/// Prototype indices by importance descending (index on ties).
pub fn by_importance(net: &ProtoNet) -> Vec<usize> {
    let importance = net.importance();
    let mut order: Vec<usize> = (0..net.n).collect();
    order.sort_by(|&i, &j| importance[j].total_cmp(&importance[i]).then(i.cmp(&j)));
    order
}

pub fn card(model: &Model, net: &ProtoNet, i: usize) -> PrototypeCard {
    let od = model.obs_dim();
    let (tau, mu, sigma, action_mode, prediction_weight) = static_term(model, net, i);
    let source_state = finite_row(&net.source_states, i, od);
    PrototypeCard {
        index: i,
        importance: net.importance_of(i),
        tau,
        mu,
        sigma,
        action_mode,
        prediction_weight,
        source_step: source_state.as_ref().and(net.source_steps.as_ref()).map(|s| s[i] as u64),
        source_state,
        drift: net.drift.as_ref().map(|d| d[i]).filter(|d| d.is_finite()),
        nearest_state: finite_row(&net.nearest_states, i, od),
    }
}

/// The `top` prototypes by importance (all when `None`).
pub fn gallery(model: &Model, top: Option<usize>) -> Result<Vec<PrototypeCard>> {
    let net = model
        .proto()
        .ok_or_else(|| ExplainError::invalid(format!("a {} model has no prototypes", model.info.algo)))?;
    let mut order = by_importance(net);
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
