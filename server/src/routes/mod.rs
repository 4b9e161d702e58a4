//! Request handlers, one module per group of routes.

pub mod assets;
pub mod episode;
pub mod explain;
pub mod models;
pub mod ops;
pub mod runs;
pub mod sweeps;

use crate::error::{ApiError, ApiResult};
use crate::registry::{plausible_id, Loaded};
use crate::AppState;
use std::sync::Arc;

/// An SVG plot response (recomputed per model version, so never cached by the browser).
pub fn svg(body: String) -> axum::response::Response {
    use axum::http::header;
    use axum::response::IntoResponse;
    ([(header::CONTENT_TYPE, "image/svg+xml"), (header::CACHE_CONTROL, "no-cache")], body).into_response()
}

/// The model `id`, or 404 (400 for something that cannot be an id, e.g. `../x`).
pub fn model(state: &AppState, id: &str) -> ApiResult<Arc<Loaded>> {
    if !plausible_id(id) {
        return Err(ApiError::bad(format!(
            "`{}` is not a model id (ids are checkpoint paths under the models directory joined by `:`)",
            id.chars().take(80).collect::<String>()
        )));
    }
    state
        .registry
        .get(id)
        .ok_or_else(|| ApiError::NotFound(format!("no model `{id}`; GET /api/models lists them")))
}

/// The model `id`, which must have prototypes.
pub fn proto_model(state: &AppState, id: &str) -> ApiResult<Arc<Loaded>> {
    let m = model(state, id)?;
    if m.model.proto().is_none() {
        return Err(ApiError::bad(format!(
            "model `{id}` is a {} model and has no prototypes",
            m.model.info.algo
        )));
    }
    Ok(m)
}
