//! Who may ask: the bearer token on /api, /explain and /readyz (the dashboard page, health,
//! metrics and the OpenAPI document stay open so probes and the login page work), and, when
//! there is no token, the `Host` check that keeps web pages from reading a loopback server
//! through DNS rebinding (as Jupyter Server refuses non-local Host headers unless remote
//! access is allowed).

use crate::error::ApiError;
use crate::AppState;
use axum::extract::{Request, State};
use axum::http::StatusCode;
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use std::sync::Arc;

/// `/readyz` is protected too: its failures name the files under the models directory.
fn protected(path: &str) -> bool {
    path == "/explain"
        || path.starts_with("/explain/")
        || path == "/api"
        || path.starts_with("/api/")
        || path == "/readyz"
}

/// Compares without an early exit, so the time taken does not reveal a matching prefix.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// The credentials of `Authorization: Bearer <token>`; the scheme is case-insensitive
/// (RFC 9110 §11.1), so `bearer` and `BEARER` work too.
pub fn bearer(value: &str) -> Option<&str> {
    let (scheme, rest) = value.trim_start().split_once(' ')?;
    scheme.eq_ignore_ascii_case("bearer").then(|| rest.trim())
}

pub async fn require_token(State(state): State<AppState>, req: Request, next: Next) -> Response {
    if let Some(token) = &state.token {
        if protected(req.uri().path()) {
            let given = req.headers().get("authorization").and_then(|v| v.to_str().ok()).and_then(bearer);
            match given {
                None => {
                    return ApiError::Unauthorized("this server needs `Authorization: Bearer <token>`".into())
                        .into_response()
                }
                Some(t) if !constant_time_eq(t.as_bytes(), token.as_bytes()) => {
                    return ApiError::Unauthorized("wrong bearer token".into()).into_response()
                }
                Some(_) => {}
            }
        }
    }
    next.run(req).await
}

/// The host part of a `Host` header value (`name`, `name:port`, `[v6]:port`), lowercase.
fn host_name(value: &str) -> String {
    let v = value.trim();
    let name = if let Some(rest) = v.strip_prefix('[') {
        rest.split(']').next().unwrap_or("")
    } else {
        v.rsplit_once(':').filter(|(_, port)| port.chars().all(|c| c.is_ascii_digit())).map_or(v, |(h, _)| h)
    };
    name.trim_end_matches('.').to_ascii_lowercase()
}

/// Whether `name` is this machine by every browser's reading: `localhost` (and
/// `*.localhost`, RFC 6761), or a loopback address.
fn is_local(name: &str) -> bool {
    name == "localhost"
        || name.ends_with(".localhost")
        || name.parse::<std::net::IpAddr>().is_ok_and(|ip| ip.is_loopback())
}

/// Without a token (and without `--allow-remote`): a request whose `Host` is not local nor an
/// `--allow-host` name gets 403. A request with no Host header passes: browsers always send
/// one, so it cannot be a rebound page.
pub async fn check_host(
    State(allowed): State<Option<Arc<Vec<String>>>>,
    req: Request,
    next: Next,
) -> Response {
    if let Some(allowed) = &allowed {
        if let Some(value) = req.headers().get("host") {
            let name = value.to_str().map(host_name).unwrap_or_default();
            if !is_local(&name) && !allowed.iter().any(|a| a.eq_ignore_ascii_case(&name)) {
                return ApiError::Status(
                    StatusCode::FORBIDDEN,
                    format!(
                        "Host `{}` is not this machine: without --token the server answers only \
                         localhost and loopback addresses (add names with --allow-host, or serve \
                         with --token)",
                        name.chars().take(80).collect::<String>()
                    ),
                )
                .into_response();
            }
        }
    }
    next.run(req).await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bearer_scheme_is_case_insensitive_and_hosts_parse() {
        assert_eq!(bearer("Bearer abc"), Some("abc"));
        assert_eq!(bearer("bearer abc"), Some("abc"));
        assert_eq!(bearer("BEARER  abc "), Some("abc"));
        assert_eq!(bearer("Basic abc"), None);
        assert_eq!(bearer("Bearer"), None);
        for (h, local) in [
            ("localhost:8080", true),
            ("LOCALHOST", true),
            ("app.localhost:1", true),
            ("127.0.0.1:8080", true),
            ("127.1.2.3", true),
            ("[::1]:8080", true),
            ("evil.example:8080", false),
            ("localhost.evil.example", false),
            ("192.168.1.4:80", false),
        ] {
            assert_eq!(is_local(&host_name(h)), local, "{h}");
        }
    }
}
