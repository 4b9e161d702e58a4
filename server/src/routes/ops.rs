//! Operational routes and cross-cutting middleware: the dashboard page, health, readiness,
//! metrics, the OpenAPI document, 404/405 fallbacks, the URI length limit and the timeout's
//! JSON error.

use crate::error::ApiError;
use crate::{AppState, MAX_URI_BYTES};
use axum::extract::{Request, State};
use axum::http::{header, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{Html, IntoResponse, Response};
use axum::{Json, Router};
use std::time::Duration;
use tower_http::timeout::TimeoutLayer;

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

/// 414 for URIs beyond [`MAX_URI_BYTES`]. A small middleware of our own: tower-http's `limit`
/// bounds request bodies only (axum's `DefaultBodyLimit` does that here, with the JSON error
/// through the extractors), and hyper's own URI limit is far larger and answers without a body.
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

/// 408 when a request takes longer than `limit`: tower-http's timeout, whose own 408 has an
/// empty body, with that response given the crate's JSON error.
pub fn with_timeout<S: Clone + Send + Sync + 'static>(router: Router<S>, limit: Duration) -> Router<S> {
    router.layer(TimeoutLayer::with_status_code(StatusCode::REQUEST_TIMEOUT, limit)).layer(
        middleware::map_response(move |res: Response| async move {
            // Our handlers' errors always carry a JSON body; only the layer's 408 has none.
            if res.status() != StatusCode::REQUEST_TIMEOUT || res.headers().contains_key(header::CONTENT_TYPE)
            {
                return res;
            }
            ApiError::Status(
                StatusCode::REQUEST_TIMEOUT,
                format!("the request took longer than {} s", limit.as_secs_f64()),
            )
            .into_response()
        }),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::body::Body;
    use axum::routing::get;
    use tower::ServiceExt;

    #[tokio::test]
    async fn a_slow_request_gets_408_with_the_json_error() {
        let slow = Router::new()
            .route("/slow", get(|| async { tokio::time::sleep(Duration::from_secs(600)).await }))
            .route("/fast", get(|| async { "ok" }));
        let app = with_timeout(slow, Duration::from_millis(50));
        let req = |uri: &str| axum::http::Request::get(uri).body(Body::empty()).unwrap();
        let res = app.clone().oneshot(req("/slow")).await.unwrap();
        assert_eq!(res.status(), StatusCode::REQUEST_TIMEOUT);
        let body = axum::body::to_bytes(res.into_body(), 1 << 16).await.unwrap();
        let v: serde_json::Value = serde_json::from_slice(&body).unwrap();
        assert_eq!(v["error"], "the request took longer than 0.05 s");
        assert_eq!(app.oneshot(req("/fast")).await.unwrap().status(), StatusCode::OK);
    }
}
