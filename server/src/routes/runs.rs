//! Metrics that run episodes: fidelity (on the heavy pool, shared by identical requests in
//! flight, cancelled when they all go, cached) and pruning sweeps (jobs, cancellable).

use super::{proto_model, svg};
use crate::error::{ApiError, ApiResult};
use crate::jobs::{JobView, PruningParams, SubmitError};
use crate::params::{check_range, parse_int, NoParams, Query};
use crate::registry::Loaded;
use crate::AppState;
use axum::extract::rejection::JsonRejection;
use axum::extract::{Path, State};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use inspector_explain::fidelity::{
    fidelity_cancellable as compute_fidelity, FidelityReport, MAX_EPISODES as MAX_FIDELITY_EPISODES,
};
use inspector_explain::plots;
use inspector_explain::pruning::{PruningSweep, MAX_EPISODES as MAX_PRUNING_EPISODES};
use serde::Deserialize;
use std::sync::Arc;

/// `?episodes=E&seed=S` (E ≤ 200, default 30; S default 0).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FidelityQuery {
    episodes: Option<u64>,
    seed: Option<u64>,
}

/// `GET /api/models/{id}/fidelity?episodes=E&seed=S`.
pub async fn fidelity(
    State(state): State<AppState>,
    Path(id): Path<String>,
    Query(q): Query<FidelityQuery>,
) -> ApiResult<Json<Arc<FidelityReport>>> {
    let episodes =
        check_range(q.episodes.unwrap_or(30), "episodes", 1, MAX_FIDELITY_EPISODES as u64)? as usize;
    let seed = check_range(q.seed.unwrap_or(0), "seed", 0, u32::MAX as u64)?;
    let l = proto_model(&state, &id)?;
    if let Some(r) = state.caches.fidelity.get(&l.id, l.version, &(episodes, seed)) {
        return Ok(Json(r));
    }
    // The key names everything the report depends on: identical requests share one job.
    let key = format!("fidelity|{}|{}|{episodes}|{seed}", l.id, l.version);
    let model = l.model.clone();
    let report: Arc<FidelityReport> = state
        .heavy
        .run("fidelity", Some(key), move |cancel| Ok(compute_fidelity(&model, episodes, seed, cancel)?))
        .await?;
    state.caches.fidelity.insert(&state.registry, &l.id, l.version, (episodes, seed), report.clone());
    Ok(Json(report))
}

/// `GET /api/models/{id}/fidelity.svg?episodes=E&seed=S`: the deletion and insertion curves of
/// that same (cached) report, drawn as the reports draw them.
pub async fn fidelity_svg(
    state: State<AppState>,
    id: Path<String>,
    query: Query<FidelityQuery>,
) -> ApiResult<Response> {
    let Json(report) = fidelity(state, id, query).await?;
    Ok(svg(plots::curves_svg(&report)))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PruningRequest {
    #[serde(default = "default_episodes")]
    episodes: u64,
    #[serde(default)]
    seed: u64,
    #[serde(default)]
    ks: Option<Vec<u64>>,
}

fn default_episodes() -> u64 {
    30
}

/// `POST /api/models/{id}/pruning` → 202 and the job (done at once when cached).
pub async fn pruning_submit(
    State(state): State<AppState>,
    Path(id): Path<String>,
    _: Query<NoParams>,
    body: Result<Json<PruningRequest>, JsonRejection>,
) -> ApiResult<Response> {
    let l = proto_model(&state, &id)?;
    let Json(req) = body?;
    let n = l.model.n_prototypes();
    let episodes = check_range(req.episodes, "episodes", 1, MAX_PRUNING_EPISODES as u64)? as usize;
    let seed = check_range(req.seed, "seed", 0, u32::MAX as u64)?;
    let ks = match req.ks {
        None => None,
        Some(ks) => {
            if ks.is_empty() {
                return Err(ApiError::bad("`ks` is empty (omit it to sweep k = 0 … N−1)"));
            }
            if ks.len() > n {
                return Err(ApiError::bad(format!(
                    "`ks` has {} entries; the model has {n} prototypes",
                    ks.len()
                )));
            }
            let mut out = Vec::with_capacity(ks.len());
            for k in ks {
                if k >= n as u64 {
                    return Err(ApiError::bad(format!(
                        "k = {k} would remove every prototype; ks must be in 0..{n}"
                    )));
                }
                out.push(k as usize);
            }
            out.sort_unstable();
            out.dedup();
            Some(out)
        }
    };
    let params = PruningParams { episodes, seed, ks };
    match state.jobs.submit(&state.heavy, &state.registry, &l.id, l.version, l.model.clone(), params) {
        Ok(job) => {
            let url = format!("/api/jobs/{}", job.id);
            Ok((StatusCode::ACCEPTED, [(header::LOCATION, url)], Json(job.view())).into_response())
        }
        Err(SubmitError::Busy) => Err(ApiError::TooManyRequests(format!(
            "{} sweeps are already queued or running; try again when one finishes",
            crate::jobs::MAX_PENDING
        ))),
    }
}

pub async fn job(
    State(state): State<AppState>,
    Path(id): Path<String>,
    _: Query<NoParams>,
) -> ApiResult<Json<JobView>> {
    let n = parse_int(&id, "job id", 0, u64::MAX)?;
    let job = state.jobs.get(n).ok_or_else(|| ApiError::NotFound(format!("no job {n}")))?;
    Ok(Json(job.view()))
}

/// `DELETE /api/jobs/{id}`: cancels a queued or running job → 202 and the job (status
/// `cancelled`; a running sweep stops at its next k); 204 when it had already ended (done,
/// failed or cancelled: nothing changes); 404 for an unknown job.
pub async fn job_cancel(
    State(state): State<AppState>,
    Path(id): Path<String>,
    _: Query<NoParams>,
) -> ApiResult<Response> {
    let n = parse_int(&id, "job id", 0, u64::MAX)?;
    let (job, cancelled) = state.jobs.cancel(n).ok_or_else(|| ApiError::NotFound(format!("no job {n}")))?;
    if cancelled {
        Ok((StatusCode::ACCEPTED, Json(job.view())).into_response())
    } else {
        Ok(StatusCode::NO_CONTENT.into_response())
    }
}

/// The latest finished sweep of the model's current version, or 404.
fn latest_sweep(state: &AppState, l: &Loaded) -> ApiResult<Arc<PruningSweep>> {
    state.jobs.latest(&l.id, l.version).ok_or_else(|| {
        ApiError::NotFound(format!(
            "no finished pruning sweep for `{id}` (version {}); POST /api/models/{id}/pruning first",
            l.version,
            id = l.id
        ))
    })
}

/// `GET /api/models/{id}/pruning`: the latest finished sweep of the model's current version
/// (what a dashboard shows again after a reload).
pub async fn pruning_latest(
    State(state): State<AppState>,
    Path(id): Path<String>,
    _: Query<NoParams>,
) -> ApiResult<Json<Arc<PruningSweep>>> {
    let l = proto_model(&state, &id)?;
    let sweep = latest_sweep(&state, &l)?;
    Ok(Json(sweep))
}

/// The latest finished sweep of the model's current version.
pub async fn pruning_svg(
    State(state): State<AppState>,
    Path(id): Path<String>,
    _: Query<NoParams>,
) -> ApiResult<Response> {
    let l = proto_model(&state, &id)?;
    let sweep = latest_sweep(&state, &l)?;
    Ok(svg(plots::pruning_svg(&sweep)))
}
