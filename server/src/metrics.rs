//! Prometheus metrics: request counts by route and status, and latency histograms by route.
//! Routes are the router's templates (`/api/models/{id}`), fixed at start-up, so recording a
//! request is a few relaxed atomic adds and never takes a lock.

use axum::extract::{MatchedPath, Request, State};
use axum::middleware::Next;
use axum::response::Response;
use std::collections::HashMap;
use std::fmt::Write;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// Something else that writes metrics into `/metrics`: the heavy pool, the caches.
pub trait Source: Send + Sync {
    /// Appends its metrics in the Prometheus text format.
    fn render(&self, out: &mut String);
}

/// Upper bounds of the latency buckets, in seconds.
const BUCKETS: [f64; 13] =
    [0.00005, 0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.05, 0.1, 0.5, 1.0, 5.0];
/// Status codes counted individually; others are counted as `other`.
const CODES: [u16; 18] =
    [200, 202, 204, 304, 400, 401, 403, 404, 405, 408, 409, 413, 414, 415, 422, 429, 500, 503];

#[derive(Default)]
struct RouteStats {
    by_code: [AtomicU64; CODES.len() + 1],
    buckets: [AtomicU64; BUCKETS.len()],
    count: AtomicU64,
    sum_ns: AtomicU64,
}

/// The registry of per-route metrics.
pub struct Metrics {
    routes: HashMap<&'static str, RouteStats>,
    /// The templates split into segments, for [`Metrics::route_of`].
    templates: Vec<(&'static str, Vec<&'static str>)>,
    unmatched: RouteStats,
    /// Rendered after the request metrics (not on the request path: a lock is fine).
    sources: Mutex<Vec<Arc<dyn Source>>>,
}

impl Metrics {
    pub fn new(routes: &[&'static str]) -> Arc<Self> {
        Arc::new(Self {
            routes: routes.iter().map(|r| (*r, RouteStats::default())).collect(),
            templates: routes.iter().map(|r| (*r, r.split('/').collect())).collect(),
            unmatched: Default::default(),
            sources: Mutex::default(),
        })
    }

    /// Adds `source` to what [`Metrics::render`] writes.
    pub fn add_source(&self, source: Arc<dyn Source>) {
        self.sources.lock().expect("metrics sources").push(source);
    }

    /// The route template `path` falls under (`{x}` matches one non-empty segment), whatever
    /// answered it: a handler, or a layer before routing (401, 403, 408, 413, 414).
    pub fn route_of(&self, path: &str) -> Option<&'static str> {
        let segments: Vec<&str> = path.split('/').collect();
        self.templates
            .iter()
            .find(|(_, t)| {
                t.len() == segments.len()
                    && t.iter().zip(&segments).all(
                        |(t, s)| {
                            if t.starts_with('{') {
                                !s.is_empty()
                            } else {
                                t == s
                            }
                        },
                    )
            })
            .map(|(r, _)| *r)
    }

    fn record(&self, route: Option<&str>, status: u16, seconds: f64) {
        let stats = route.and_then(|r| self.routes.get(r)).unwrap_or(&self.unmatched);
        let slot = CODES.iter().position(|&c| c == status).unwrap_or(CODES.len());
        stats.by_code[slot].fetch_add(1, Ordering::Relaxed);
        if let Some(b) = BUCKETS.iter().position(|&b| seconds <= b) {
            stats.buckets[b].fetch_add(1, Ordering::Relaxed);
        }
        stats.count.fetch_add(1, Ordering::Relaxed);
        stats.sum_ns.fetch_add((seconds * 1e9) as u64, Ordering::Relaxed);
    }

    /// The Prometheus text exposition (format 0.0.4).
    pub fn render(&self) -> String {
        let mut out = String::new();
        out.push_str("# HELP protosac_http_requests_total HTTP requests by route and status.\n");
        out.push_str("# TYPE protosac_http_requests_total counter\n");
        let mut routes: Vec<(&str, &RouteStats)> = self.routes.iter().map(|(k, v)| (*k, v)).collect();
        routes.sort_by_key(|(k, _)| *k);
        routes.push(("unmatched", &self.unmatched));
        for (route, s) in &routes {
            for (slot, n) in s.by_code.iter().enumerate() {
                let n = n.load(Ordering::Relaxed);
                if n > 0 {
                    let code = CODES.get(slot).map(|c| c.to_string()).unwrap_or_else(|| "other".into());
                    let _ = writeln!(
                        out,
                        "protosac_http_requests_total{{route=\"{route}\",status=\"{code}\"}} {n}"
                    );
                }
            }
        }
        out.push_str("# HELP protosac_http_request_duration_seconds Request latency by route.\n");
        out.push_str("# TYPE protosac_http_request_duration_seconds histogram\n");
        for (route, s) in &routes {
            let mut cum = 0;
            for (b, n) in BUCKETS.iter().zip(&s.buckets) {
                cum += n.load(Ordering::Relaxed);
                let _ = writeln!(
                    out,
                    "protosac_http_request_duration_seconds_bucket{{route=\"{route}\",le=\"{b}\"}} {cum}"
                );
            }
            let count = s.count.load(Ordering::Relaxed);
            let _ = writeln!(
                out,
                "protosac_http_request_duration_seconds_bucket{{route=\"{route}\",le=\"+Inf\"}} {count}"
            );
            let sum = s.sum_ns.load(Ordering::Relaxed) as f64 / 1e9;
            let _ = writeln!(out, "protosac_http_request_duration_seconds_sum{{route=\"{route}\"}} {sum}");
            let _ =
                writeln!(out, "protosac_http_request_duration_seconds_count{{route=\"{route}\"}} {count}");
        }
        for source in self.sources.lock().expect("metrics sources").iter() {
            source.render(&mut out);
        }
        out
    }
}

/// Middleware (outermost): time the request and count it under its route template: the one
/// the router matched ([`tag_route`] passes it out on the response), else the one its path
/// falls under (answers of the layers before routing: auth, the URI limit, the timeout).
pub async fn track(State(metrics): State<Arc<Metrics>>, req: Request, next: Next) -> Response {
    let start = Instant::now();
    let fallback = metrics.route_of(req.uri().path());
    let res = next.run(req).await;
    let route = res.extensions().get::<MatchedPath>().map(|m| m.as_str()).or(fallback);
    metrics.record(route, res.status().as_u16(), start.elapsed().as_secs_f64());
    res
}

/// Route layer: copies the matched route template onto the response for [`track`].
pub async fn tag_route(req: Request, next: Next) -> Response {
    let matched = req.extensions().get::<MatchedPath>().cloned();
    let mut res = next.run(req).await;
    if let Some(m) = matched {
        res.extensions_mut().insert(m);
    }
    res
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_path_falls_under_its_route_template() {
        let m = Metrics::new(crate::ROUTES);
        assert_eq!(m.route_of("/api/models/run:agent/fidelity"), Some("/api/models/{id}/fidelity"));
        assert_eq!(
            m.route_of("/api/models/a/prototypes/3/state.png"),
            Some("/api/models/{id}/prototypes/{i}/state.png")
        );
        assert_eq!(m.route_of("/explain"), Some("/explain"));
        assert_eq!(m.route_of("/api/models//fidelity"), None);
        assert_eq!(m.route_of("/nope"), None);
        // A 408 of the timeout layer (no matched route on the response) counts under its route.
        m.record(m.route_of("/api/models/a/fidelity"), 408, 60.0);
        assert!(m
            .render()
            .contains(r#"protosac_http_requests_total{route="/api/models/{id}/fidelity",status="408"} 1"#));
    }
}
