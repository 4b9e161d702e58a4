//! Per-state explanations: `GET /explain?state=…` and the batch `POST /api/models/{id}/explain`.

use super::model;
use crate::error::{ApiError, ApiResult};
use crate::params::{check_range, NoParams, Query, StateParam};
use crate::{AppState, MAX_BATCH};
use axum::extract::rejection::JsonRejection;
use axum::extract::{Path, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum::Json;
use inspector_explain::{explain, Explanation};
use serde::Deserialize;

/// Picks the model named by `model=`, or the only one loaded.
fn pick(state: &AppState, id: Option<&str>) -> ApiResult<std::sync::Arc<crate::registry::Loaded>> {
    match id {
        Some(id) => model(state, id),
        None => {
            let all = state.registry.list();
            match all.len() {
                1 => Ok(all[0].clone()),
                0 => Err(ApiError::NotFound("no models are loaded".into())),
                n => {
                    let ids: Vec<&str> = all.iter().take(10).map(|l| l.id.as_str()).collect();
                    Err(ApiError::bad(format!(
                        "`model` is required: {n} models are loaded ({}{})",
                        ids.join(", "),
                        if n > 10 { ", …" } else { "" }
                    )))
                }
            }
        }
    }
}

fn top_of(p: Option<u64>, n: usize) -> ApiResult<Option<usize>> {
    match p {
        Some(0) => Err(ApiError::bad("`top` must be at least 1")),
        Some(k) => Ok(Some((k as usize).min(n.max(1)))),
        None => Ok(None),
    }
}

/// `GET /explain?state=…[&model=…][&top=…]`.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExplainQuery {
    state: StateParam,
    model: Option<String>,
    top: Option<u64>,
}

pub async fn explain_get(
    State(state): State<AppState>,
    Query(q): Query<ExplainQuery>,
) -> ApiResult<Response> {
    let l = pick(&state, q.model.as_deref())?;
    let top = match q.top {
        Some(t) => top_of(Some(check_range(t, "top", 0, 1 << 20)?), l.model.n_prototypes())?,
        None => None,
    };
    let mut body = Vec::with_capacity(8 << 10);
    l.json.write(&l.model, &l.id, &q.state.0, top, &mut body)?;
    Ok(([(header::CONTENT_TYPE, "application/json")], body).into_response())
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BatchRequest {
    states: Vec<Vec<f64>>,
    #[serde(default)]
    top: Option<u64>,
}

pub async fn explain_batch(
    State(state): State<AppState>,
    Path(id): Path<String>,
    _: Query<NoParams>,
    body: Result<Json<BatchRequest>, JsonRejection>,
) -> ApiResult<Json<Vec<Explanation>>> {
    let l = model(&state, &id)?;
    let Json(req) = body?;
    if req.states.is_empty() {
        return Err(ApiError::bad("`states` is empty"));
    }
    if req.states.len() > MAX_BATCH {
        return Err(ApiError::bad(format!(
            "`states` has {} entries; the limit is {MAX_BATCH} per request",
            req.states.len()
        )));
    }
    let top = top_of(req.top, l.model.n_prototypes())?;
    let mut out = Vec::with_capacity(req.states.len());
    for (k, s) in req.states.iter().enumerate() {
        let s32: Vec<f32> = s.iter().map(|&v| v as f32).collect();
        let e = explain(&l.model, &l.id, &s32, top).map_err(|e| {
            let status = ApiError::from(e);
            ApiError::Status(status.status(), format!("states[{k}]: {status}"))
        })?;
        out.push(e);
    }
    Ok(Json(out))
}
