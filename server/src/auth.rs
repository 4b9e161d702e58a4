//! Bearer-token authentication for /api and /explain (the dashboard page, health, readiness,
//! metrics and the OpenAPI document stay open so probes and the login page work).

use crate::error::ApiError;
use crate::AppState;
use axum::extract::{Request, State};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

fn protected(path: &str) -> bool {
    path == "/explain" || path.starts_with("/explain/") || path == "/api" || path.starts_with("/api/")
}

/// Compares without an early exit, so the time taken does not reveal a matching prefix.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

pub async fn require_token(State(state): State<AppState>, req: Request, next: Next) -> Response {
    if let Some(token) = &state.token {
        if protected(req.uri().path()) {
            let given = req
                .headers()
                .get("authorization")
                .and_then(|v| v.to_str().ok())
                .and_then(|v| v.strip_prefix("Bearer "));
            match given {
                None => {
                    return ApiError::Unauthorized("this server needs `Authorization: Bearer <token>`".into())
                        .into_response()
                }
                Some(t) if !constant_time_eq(t.trim().as_bytes(), token.as_bytes()) => {
                    return ApiError::Unauthorized("wrong bearer token".into()).into_response()
                }
                Some(_) => {}
            }
        }
    }
    next.run(req).await
}
