//! `GET /api/sweeps`: the sweep directories under the models directory, their cells with
//! status, latest evaluation and model ids, as the registry's last scan read them (no file is
//! read here, so a slow or broken file never holds a request).

use crate::error::ApiResult;
use crate::params::{NoParams, Query};
use crate::sweeps::SweepView;
use crate::AppState;
use axum::extract::State;
use axum::Json;
use std::sync::Arc;

pub async fn list(State(state): State<AppState>, _: Query<NoParams>) -> ApiResult<Json<Vec<Arc<SweepView>>>> {
    Ok(Json(state.registry.sweeps()))
}
