//! Operational routes and cross-cutting middleware: the dashboard page, health, readiness,
//! metrics, the OpenAPI document, 404/405 fallbacks, the URI length limit and the timeout.

use crate::error::ApiError;
use crate::{AppState, MAX_URI_BYTES, REQUEST_TIMEOUT};
use axum::extract::{Request, State};
use axum::http::{header, StatusCode};
use axum::middleware::Next;
use axum::response::{Html, IntoResponse, Response};
use axum::Json;

/// The dashboard, compiled into the binary so the server is one file.
const INDEX_HTML: &str = include_str!("../../../web/index.html");

pub async fn index() -> Html<&'static str> {
    Html(INDEX_HTML)
}

pub async fn healthz() -> Json<serde_json::Value> {
    Json(serde_json::json!({ "status": "ok" }))
}

/// Ready once the models directory has been scanned; lists files that failed to load.
pub async fn readyz(State(state): State<AppState>) -> Response {
    let ready = state.registry.scans() > 0;
    let body = serde_json::json!({
        "status": if ready { "ready" } else { "loading" },
        "models": state.registry.list().len(),
        "failures": state.registry.failures(),
    });
    let status = if ready { StatusCode::OK } else { StatusCode::SERVICE_UNAVAILABLE };
    (status, Json(body)).into_response()
}

pub async fn metrics(State(state): State<AppState>) -> Response {
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4; charset=utf-8")], state.metrics.render())
        .into_response()
}

pub async fn openapi() -> Response {
    ([(header::CONTENT_TYPE, "application/json")], crate::openapi::document()).into_response()
}

pub async fn not_found(req: Request) -> ApiError {
    ApiError::NotFound(format!(
        "no route {} {}; GET /openapi.json lists them",
        req.method(),
        truncate(req.uri().path())
    ))
}

pub async fn method_not_allowed(req: Request) -> ApiError {
    ApiError::Status(
        StatusCode::METHOD_NOT_ALLOWED,
        format!("{} is not allowed on {}", req.method(), truncate(req.uri().path())),
    )
}

fn truncate(s: &str) -> String {
    if s.len() > 120 {
        format!("{}…", &s[..s.floor_char_boundary(120)])
    } else {
        s.to_string()
    }
}

/// 414 for URIs beyond [`MAX_URI_BYTES`].
pub async fn limit_uri(req: Request, next: Next) -> Response {
    let len = req.uri().path().len() + req.uri().query().map(|q| q.len() + 1).unwrap_or(0);
    if len > MAX_URI_BYTES {
        return ApiError::Status(
            StatusCode::URI_TOO_LONG,
            format!(
                "the request URI is {len} bytes; the limit is {MAX_URI_BYTES} (send large states, \
                 e.g. image observations, as JSON: POST /api/models/{{id}}/explain {{\"states\": [[...]]}})"
            ),
        )
        .into_response();
    }
    next.run(req).await
}

/// 408 when a request takes longer than [`REQUEST_TIMEOUT`].
pub async fn timeout(req: Request, next: Next) -> Response {
    match tokio::time::timeout(REQUEST_TIMEOUT, next.run(req)).await {
        Ok(res) => res,
        Err(_) => ApiError::Status(
            StatusCode::REQUEST_TIMEOUT,
            format!("the request took longer than {} s", REQUEST_TIMEOUT.as_secs()),
        )
        .into_response(),
    }
}
