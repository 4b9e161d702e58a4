//! The dashboard's stylesheet and ES modules (`web/style.css`, `web/js/*.js`), compiled into
//! the binary like the page itself and served at `/assets/{file}`. They are open like `/`
//! (the token guards /api and /explain only): the same for everyone, holding no data. Each
//! answer carries an ETag of its bytes and `no-cache`, so a browser revalidates (304) and
//! never runs modules of an older server.

use crate::error::ApiError;
use axum::extract::Path;
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};

/// One embedded file.
pub struct Asset {
    pub name: &'static str,
    pub content_type: &'static str,
    pub body: &'static str,
    etag: u64,
}

/// FNV-1a, computed at compile time: an ETag needs change detection, not cryptography.
const fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    let mut i = 0;
    while i < bytes.len() {
        h ^= bytes[i] as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
        i += 1;
    }
    h
}

const CSS: &str = "text/css; charset=utf-8";
const JS: &str = "text/javascript; charset=utf-8";

macro_rules! asset {
    ($name:literal, $path:literal, $type:expr) => {{
        const BODY: &str = include_str!(concat!("../../../web/", $path));
        Asset { name: $name, content_type: $type, body: BODY, etag: fnv1a(BODY.as_bytes()) }
    }};
}

/// Every file the page loads. The modules import each other by relative name (`./api.js`), so
/// they are served flat beside one another.
pub const ASSETS: &[Asset] = &[
    asset!("style.css", "style.css", CSS),
    asset!("main.js", "js/main.js", JS),
    asset!("api.js", "js/api.js", JS),
    asset!("format.js", "js/format.js", JS),
    asset!("status.js", "js/status.js", JS),
    asset!("token.js", "js/token.js", JS),
    asset!("selection.js", "js/selection.js", JS),
    asset!("models.js", "js/models.js", JS),
    asset!("sweeps.js", "js/sweeps.js", JS),
    asset!("explorer.js", "js/explorer.js", JS),
    asset!("helper.js", "js/helper.js", JS),
    asset!("decision.js", "js/decision.js", JS),
    asset!("gallery.js", "js/gallery.js", JS),
    asset!("pruning.js", "js/pruning.js", JS),
    asset!("fidelity.js", "js/fidelity.js", JS),
    asset!("episode.js", "js/episode.js", JS),
];

/// The names under `/assets/` (for the OpenAPI document).
pub fn names() -> Vec<&'static str> {
    ASSETS.iter().map(|a| a.name).collect()
}

/// `GET /assets/{file}`: the file, 304 when `If-None-Match` holds its ETag, 404 for other names.
pub async fn asset(Path(file): Path<String>, headers: HeaderMap) -> Result<Response, ApiError> {
    let a = ASSETS.iter().find(|a| a.name == file).ok_or_else(|| {
        ApiError::NotFound(format!(
            "no asset `{}`; the dashboard's are {}",
            file.chars().take(80).collect::<String>(),
            names().join(", ")
        ))
    })?;
    let etag = format!("\"{:016x}\"", a.etag);
    let etag_value = HeaderValue::from_str(&etag).map_err(|e| ApiError::Internal(e.to_string()))?;
    let cache = (header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    let fresh = headers
        .get(header::IF_NONE_MATCH)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.split(',').any(|t| t.trim() == etag || t.trim() == "*"));
    if fresh {
        return Ok((StatusCode::NOT_MODIFIED, [(header::ETAG, etag_value), cache]).into_response());
    }
    let content_type = (header::CONTENT_TYPE, HeaderValue::from_static(a.content_type));
    Ok(([content_type, (header::ETAG, etag_value), cache], a.body).into_response())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_module_the_page_imports_is_served() {
        // Each `from "./x.js"` in a served module, and the page's own references, name an asset.
        let mut wanted = vec!["style.css".to_string(), "main.js".to_string()];
        for a in ASSETS {
            for part in a.body.split("from \"./").skip(1) {
                wanted.push(part.split('"').next().unwrap_or_default().to_string());
            }
        }
        let page = include_str!("../../../web/index.html");
        assert!(page.contains("href=\"assets/style.css\"") && page.contains("src=\"assets/main.js\""));
        for w in &wanted {
            assert!(ASSETS.iter().any(|a| a.name == w), "`{w}` is imported but not served");
        }
        // And every module in web/js is listed (a new one would otherwise 404 in the browser).
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../web/js");
        for f in std::fs::read_dir(&dir).expect("web/js") {
            let name = f.expect("entry").file_name().to_string_lossy().to_string();
            assert!(ASSETS.iter().any(|a| a.name == name), "web/js/{name} is not in ASSETS");
        }
        let names = names();
        let mut unique = names.clone();
        unique.sort_unstable();
        unique.dedup();
        assert_eq!(unique.len(), names.len(), "duplicate asset names");
    }

    #[tokio::test]
    async fn etag_revalidates_and_unknown_names_are_404() {
        let res = asset(Path("api.js".into()), HeaderMap::new()).await.expect("api.js");
        assert_eq!(res.status(), StatusCode::OK);
        assert!(res.headers()[header::CONTENT_TYPE].to_str().unwrap().starts_with("text/javascript"));
        let etag = res.headers()[header::ETAG].clone();
        let mut h = HeaderMap::new();
        h.insert(header::IF_NONE_MATCH, etag);
        let res = asset(Path("api.js".into()), h).await.expect("api.js");
        assert_eq!(res.status(), StatusCode::NOT_MODIFIED);
        let err = asset(Path("../Cargo.toml".into()), HeaderMap::new()).await.unwrap_err();
        assert_eq!(err.status(), StatusCode::NOT_FOUND);
    }
}
