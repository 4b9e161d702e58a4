//! The models and their prototypes: listing, config, gallery, images and plots.

use super::{model, proto_model, svg};
use crate::error::{ApiError, ApiResult};
use crate::params::{check_range, parse_int, NoParams, Query};
use crate::registry::Loaded;
use crate::sweeps::Membership;
use crate::AppState;
use axum::extract::{Path, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum::Json;
use inspector_envs::metadata::{self, EnvMetadata};
use inspector_explain::{gallery, plots};
use serde::Serialize;
use std::sync::Arc;

#[derive(Serialize)]
pub struct ModelSummary {
    pub id: String,
    pub file: String,
    pub env: String,
    pub algo: inspector_explain::Algo,
    pub step: u64,
    pub seed: u64,
    pub n_prototypes: usize,
    /// The prediction layer of a prototype model: `mixture` (eq. 10–11) or `linear` (eq. 9);
    /// null for SAC.
    pub head: Option<inspector_explain::breakdown::HeadKind>,
    /// How its stochastic policy samples: `gaussian`, `gsde` or `deterministic`.
    pub distribution: inspector_explain::model::Distribution,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub version: u64,
    /// A run's `best.safetensors`: the evaluation that made it the best (null otherwise).
    pub evaluation: Option<inspector_explain::evaluate::Evaluation>,
    /// What the observation and action dimensions are called, their units, presets.
    pub env_metadata: EnvMetadata,
    /// The sweep directory it belongs to (`dir` in `/api/sweeps`), null outside a sweep.
    pub sweep: Option<String>,
    /// The name of its sweep cell, null outside a sweep.
    pub cell: Option<String>,
}

pub fn summary(l: &Loaded, membership: Option<Membership>) -> ModelSummary {
    let (sweep, cell) = membership.map(|m| (m.sweep, m.cell)).unzip();
    let m = &l.model;
    ModelSummary {
        id: l.id.clone(),
        file: l.file.clone(),
        env: m.info.env_id.clone(),
        algo: m.info.algo,
        step: m.info.step,
        seed: m.info.seed,
        n_prototypes: m.n_prototypes(),
        head: m.proto().map(inspector_explain::breakdown::HeadKind::of),
        distribution: m.distribution(),
        obs_dim: m.obs_dim(),
        act_dim: m.act_dim(),
        version: l.version,
        evaluation: m.info.evaluation.clone(),
        env_metadata: metadata::describe(
            &m.info.env_id,
            m.obs_dim(),
            m.act_dim(),
            m.image_encoder().is_some(),
        ),
        sweep,
        cell,
    }
}

pub async fn list(State(state): State<AppState>, _: Query<NoParams>) -> ApiResult<Json<Vec<ModelSummary>>> {
    Ok(Json(state.registry.list_with_membership().into_iter().map(|(l, m)| summary(&l, m)).collect()))
}

/// The model's summary plus its checkpoint config, whole.
pub async fn config(
    State(state): State<AppState>,
    Path(id): Path<String>,
    _: Query<NoParams>,
) -> ApiResult<Json<serde_json::Value>> {
    let l = model(&state, &id)?;
    let mut v = serde_json::to_value(summary(&l, state.registry.membership(&l.id)))
        .map_err(|e| ApiError::Internal(e.to_string()))?;
    v["config"] = l.model.config.clone();
    v["observation_space"] = serde_json::json!({"low": l.model.info.observation_space.low, "high": l.model.info.observation_space.high});
    v["action_space"] =
        serde_json::json!({"low": l.model.info.action_space.low, "high": l.model.info.action_space.high});
    Ok(Json(v))
}

#[derive(Serialize)]
pub struct PrototypeEntry {
    #[serde(flatten)]
    pub card: gallery::PrototypeCard,
    /// The rendered source state (null when the checkpoint has no state for it).
    pub image_url: Option<String>,
    /// The prototype's action Gaussian; null where the agent does not sample from per-prototype
    /// Gaussians (gSDE, or Shared-PW-Net's linear layer).
    pub gaussian_url: Option<String>,
}

/// `?top=K`: the K most important prototypes (default all).
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PrototypesQuery {
    top: Option<u64>,
}

pub async fn prototypes(
    State(state): State<AppState>,
    Path(id): Path<String>,
    Query(q): Query<PrototypesQuery>,
) -> ApiResult<Json<Vec<PrototypeEntry>>> {
    let l = proto_model(&state, &id)?;
    let n = l.model.n_prototypes() as u64;
    let top = check_range(q.top.unwrap_or(n), "top", 1, 1 << 20)?.min(n) as usize;
    let cards = gallery::gallery(&l.model, Some(top))?;
    let out = cards
        .into_iter()
        .map(|card| {
            let has_image = card.source_state.is_some() || card.nearest_state.is_some();
            let has_gaussian = card.sigma.is_some();
            PrototypeEntry {
                image_url: has_image.then(|| format!("/api/models/{id}/prototypes/{}/state.png", card.index)),
                gaussian_url: has_gaussian
                    .then(|| format!("/api/models/{id}/prototypes/{}/gaussian.svg", card.index)),
                card,
            }
        })
        .collect();
    Ok(Json(out))
}

fn prototype_index(l: &Loaded, raw: &str) -> ApiResult<usize> {
    let n = l.model.n_prototypes() as u64;
    let i = parse_int(raw, "prototype index", 0, u64::MAX)?;
    if i >= n {
        return Err(ApiError::NotFound(format!(
            "prototype {i} does not exist: model `{}` has {n} (0..{})",
            l.id,
            n.saturating_sub(1)
        )));
    }
    Ok(i as usize)
}

pub async fn state_png(
    State(state): State<AppState>,
    Path((id, i)): Path<(String, String)>,
    _: Query<NoParams>,
) -> ApiResult<Response> {
    let l = proto_model(&state, &id)?;
    let i = prototype_index(&l, &i)?;
    let png = match state.caches.state_png.get(&l.id, l.version, &i) {
        Some(p) => p,
        None => {
            // Rendering (a frame of a physics scene, or an image observation) runs on the
            // heavy pool, shared by identical requests in flight.
            let key = format!("state.png|{}|{}|{i}", l.id, l.version);
            let model = l.model.clone();
            let png: Arc<Vec<u8>> = state
                .heavy
                .run("state_png", Some(key), move |_cancel| {
                    gallery::state_png(&model, i)?.ok_or_else(|| {
                        ApiError::NotFound(format!(
                            "prototype {i} of `{id}` has no source state in its checkpoint"
                        ))
                    })
                })
                .await?;
            state.caches.state_png.insert(&state.registry, &l.id, l.version, i, png.clone());
            png
        }
    };
    Ok(([(header::CONTENT_TYPE, "image/png")], png.as_ref().clone()).into_response())
}

pub async fn gaussian_svg(
    State(state): State<AppState>,
    Path((id, i)): Path<(String, String)>,
    _: Query<NoParams>,
) -> ApiResult<Response> {
    let l = proto_model(&state, &id)?;
    let i = prototype_index(&l, &i)?;
    let net = l.model.proto().expect("checked by proto_model");
    let plot = plots::gaussian_svg(net, i, &l.model.info.action_space).ok_or_else(|| {
        ApiError::NotFound(format!(
            "`{id}` has no per-prototype action Gaussians that it samples from ({}): see \
             /api/models/{id}/prototypes for what its prototypes carry",
            match net.head {
                inspector_explain::model::Head::Linear { .. } => "a linear prediction layer, eq. 9",
                inspector_explain::model::Head::Mixture { .. } => "gSDE draws its noise from the latent z",
            }
        ))
    })?;
    Ok(svg(plot))
}

pub async fn tau_svg(
    State(state): State<AppState>,
    Path(id): Path<String>,
    _: Query<NoParams>,
) -> ApiResult<Response> {
    let l = proto_model(&state, &id)?;
    Ok(svg(plots::importance_svg(l.model.proto().expect("checked by proto_model"))))
}
