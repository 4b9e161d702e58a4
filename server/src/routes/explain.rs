//! Per-state explanations: `GET /explain?state=…` (on the async worker: microseconds) and the
//! batch `POST /api/models/{id}/explain` (on the heavy pool, at most `--max-batch-states`
//! states and [`MAX_BATCH_RESPONSE_BYTES`] of answer, the answer held within the heavy pool's
//! answer budget until written).

use super::model;
use crate::error::{ApiError, ApiResult};
use crate::params::{check_range, NoParams, Query, StateParam};
use crate::AppState;
use axum::body::Bytes;
use axum::extract::rejection::JsonRejection;
use axum::extract::{Path, State};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use inspector_explain::explain;
use serde::Deserialize;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// The most bytes one batch answer may have (413 beyond it): 1024 states of a 30-prototype
/// Pendulum model are ~6.4 MB. Written state by state, so an answer over it stops there.
pub const MAX_BATCH_RESPONSE_BYTES: usize = 8 << 20;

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
) -> ApiResult<Response> {
    let l = model(&state, &id)?;
    let Json(req) = body?;
    if req.states.is_empty() {
        return Err(ApiError::bad("`states` is empty"));
    }
    let max = state.heavy.limits.max_batch_states;
    if req.states.len() > max {
        return Err(ApiError::Status(
            StatusCode::PAYLOAD_TOO_LARGE,
            format!(
                "`states` has {} entries; the limit is {max} per request (--max-batch-states): split the batch",
                req.states.len()
            ),
        ));
    }
    let top = top_of(req.top, l.model.n_prototypes())?;
    // A look at the answer budget before computing (the first state's answer times the count),
    // so a server whose budget is held refuses without doing the work.
    let one = explain(&l.model, &l.id, &req.states[0].iter().map(|&v| v as f32).collect::<Vec<_>>(), top)
        .ok()
        .and_then(|e| serde_json::to_vec(&e).ok())
        .map_or(0, |v| v.len() + 1);
    // An answer larger than the whole answer budget could never be held: the cap is then that.
    let cap = MAX_BATCH_RESPONSE_BYTES.min(state.heavy.limits.answer_budget_bytes);
    let estimate = (one * req.states.len()).min(cap);
    if !state.heavy.answer_room(estimate) {
        return Err(state.heavy.answer_busy("batch_explain", estimate));
    }
    let body: Arc<Bytes> = state
        .heavy
        .run("batch_explain", None, move |cancel| batch_json(&l, &req.states, top, estimate, cap, cancel))
        .await?;
    // Held until written out: the answers waiting for slow clients stay within the budget.
    let held = state.heavy.reserve_answer("batch_explain", (*body).clone())?;
    Ok(([(header::CONTENT_TYPE, "application/json")], axum::body::Body::new(held)).into_response())
}

/// The JSON list of the breakdowns of `states`, written state by state: refused once it
/// passes [`MAX_BATCH_RESPONSE_BYTES`], stopped when `cancel` is set.
fn batch_json(
    l: &crate::registry::Loaded,
    states: &[Vec<f64>],
    top: Option<usize>,
    estimate: usize,
    cap: usize,
    cancel: &AtomicBool,
) -> ApiResult<Bytes> {
    // Sized once from the estimate (+1/8 for numbers printed longer than the first state's):
    // growing by doubling would copy megabytes and hold up to twice the answer.
    let mut out = Vec::with_capacity(estimate + estimate / 8 + 2);
    out.push(b'[');
    for (k, s) in states.iter().enumerate() {
        if cancel.load(Ordering::Relaxed) {
            return Err(ApiError::Internal("cancelled".into()));
        }
        let s32: Vec<f32> = s.iter().map(|&v| v as f32).collect();
        let e = explain(&l.model, &l.id, &s32, top).map_err(|e| {
            let status = ApiError::from(e);
            ApiError::Status(status.status(), format!("states[{k}]: {status}"))
        })?;
        if k > 0 {
            out.push(b',');
        }
        serde_json::to_writer(&mut out, &e).map_err(|e| ApiError::Internal(e.to_string()))?;
        if out.len() > cap {
            return Err(ApiError::Status(
                StatusCode::PAYLOAD_TOO_LARGE,
                format!(
                    "the answer would be over {} MiB (passed at states[{k}] of {}): send fewer states, or                      `top` to list fewer prototypes per state",
                    (cap >> 20).max(1),
                    states.len()
                ),
            ));
        }
    }
    out.push(b']');
    Ok(Bytes::from(out))
}
