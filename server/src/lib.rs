//! The ProtoSAC Inspector explanation server: a REST API over the models in a directory and
//! the browser dashboard (`web/index.html`, `web/style.css` and the ES modules `web/js/*.js`,
//! compiled in). Handlers are thin: parse, call inspector-explain, serialise. This crate does
//! not link libtorch, so the server stays small and a single-state explanation costs only its
//! arithmetic (memory and timings: docs/server.md, "Performance").

pub mod auth;
pub mod caches;
pub mod connections;
pub mod error;
pub mod heavy;
pub mod hyper_errors;
pub mod jobs;
pub mod metrics;
pub mod openapi;
pub mod params;
pub mod registry;
pub mod routes;
pub mod sweeps;

use axum::extract::DefaultBodyLimit;
use axum::middleware;
use axum::routing::{get, post};
use axum::Router;
pub use caches::Caches;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

/// Request bodies larger than this get 413.
pub const MAX_BODY_BYTES: usize = 1 << 20;
/// URIs (path + query) longer than this get 414.
pub const MAX_URI_BYTES: usize = 8 << 10;
/// Requests taking longer than this get 408 (fidelity over the maximum episodes fits well inside).
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(60);
/// The default of `--max-batch-states`: the most states one `POST /api/models/{id}/explain`
/// may hold.
pub const MAX_BATCH: usize = 1024;

/// Everything the handlers share.
#[derive(Clone)]
pub struct AppState {
    pub registry: Arc<registry::Registry>,
    pub jobs: Arc<jobs::Jobs>,
    pub metrics: Arc<metrics::Metrics>,
    /// `Authorization: Bearer <token>` required on /api and /explain when set.
    pub token: Option<Arc<str>>,
    /// Without a token: the `Host` names requests may carry (DNS rebinding; see
    /// [`auth::check_host`]); `None` answers any Host (in-process tests, `--allow-remote`).
    pub allowed_hosts: Option<Arc<Vec<String>>>,
    pub caches: Arc<Caches>,
    /// The bounded pool CPU-heavy work runs on ([`heavy::Heavy::run`]).
    pub heavy: Arc<heavy::Heavy>,
}

/// Every route template, for the metrics registry and the OpenAPI test.
pub const ROUTES: &[&str] = &[
    "/",
    "/assets/{file}",
    "/healthz",
    "/readyz",
    "/metrics",
    "/openapi.json",
    "/explain",
    "/api/models",
    "/api/sweeps",
    "/api/models/{id}",
    "/api/models/{id}/prototypes",
    "/api/models/{id}/prototypes/{i}/state.png",
    "/api/models/{id}/prototypes/{i}/gaussian.svg",
    "/api/models/{id}/tau.svg",
    "/api/models/{id}/explain",
    "/api/models/{id}/fidelity",
    "/api/models/{id}/fidelity.svg",
    "/api/models/{id}/pruning",
    "/api/models/{id}/pruning.svg",
    "/api/models/{id}/episode",
    "/api/models/{id}/episode/frames/{t}",
    "/api/jobs/{id}",
];

impl AppState {
    pub fn new(registry: Arc<registry::Registry>, token: Option<String>) -> Self {
        Self::with_limits(registry, token, heavy::HeavyLimits::default())
    }

    /// A state whose heavy work runs under `limits`.
    pub fn with_limits(
        registry: Arc<registry::Registry>,
        token: Option<String>,
        limits: heavy::HeavyLimits,
    ) -> Self {
        let metrics = metrics::Metrics::new(ROUTES);
        let heavy = heavy::Heavy::new(limits);
        let caches: Arc<Caches> = Arc::default();
        metrics.add_source(heavy.clone());
        metrics.add_source(Arc::new(caches::CacheMetrics {
            caches: caches.clone(),
            registry: registry.clone(),
        }));
        Self {
            registry,
            jobs: Arc::new(jobs::Jobs::new()),
            metrics,
            token: token.map(Arc::from),
            allowed_hosts: None,
            caches,
            heavy,
        }
    }
}

/// The application: routes, then (inside out) route tagging, auth, limits, timeout, metrics.
pub fn app(state: AppState) -> Router {
    use routes::{explain, models, ops, runs, sweeps};
    let router = Router::new()
        .route("/", get(ops::index))
        .route("/assets/{file}", get(routes::assets::asset))
        .route("/healthz", get(ops::healthz))
        .route("/readyz", get(ops::readyz))
        .route("/metrics", get(ops::metrics))
        .route("/openapi.json", get(ops::openapi))
        .route("/explain", get(explain::explain_get))
        .route("/api/models", get(models::list))
        .route("/api/sweeps", get(sweeps::list))
        .route("/api/models/{id}", get(models::config))
        .route("/api/models/{id}/prototypes", get(models::prototypes))
        .route("/api/models/{id}/prototypes/{i}/state.png", get(models::state_png))
        .route("/api/models/{id}/prototypes/{i}/gaussian.svg", get(models::gaussian_svg))
        .route("/api/models/{id}/tau.svg", get(models::tau_svg))
        .route("/api/models/{id}/explain", post(explain::explain_batch))
        .route("/api/models/{id}/fidelity", get(runs::fidelity))
        .route("/api/models/{id}/fidelity.svg", get(runs::fidelity_svg))
        .route("/api/models/{id}/pruning", post(runs::pruning_submit).get(runs::pruning_latest))
        .route("/api/models/{id}/pruning.svg", get(runs::pruning_svg))
        .route("/api/models/{id}/episode", get(routes::episode::episode))
        .route("/api/models/{id}/episode/frames/{t}", get(routes::episode::frame))
        .route("/api/jobs/{id}", get(runs::job).delete(runs::job_cancel))
        .route_layer(middleware::from_fn(metrics::tag_route))
        .fallback(ops::not_found)
        .method_not_allowed_fallback(ops::method_not_allowed)
        .layer(middleware::from_fn_with_state(state.clone(), auth::require_token))
        .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
        .layer(middleware::from_fn(ops::limit_uri))
        // Its own small state: a clone of the whole AppState per request shows in profiles.
        .layer(middleware::from_fn_with_state(state.allowed_hosts.clone(), auth::check_host));
    ops::with_timeout(router, REQUEST_TIMEOUT)
        .layer(middleware::from_fn(error::json_errors))
        .layer(middleware::from_fn_with_state(state.metrics.clone(), metrics::track))
        .with_state(state)
}

/// How `protosac serve` runs.
pub struct ServeOptions {
    pub models: std::path::PathBuf,
    pub addr: SocketAddr,
    pub token: Option<String>,
    pub poll: Duration,
    /// Slow and idle clients, connection count, shutdown ([`connections`]).
    pub limits: connections::ConnLimits,
    /// Without a token, `Host` names accepted besides the loopback ones (`--allow-host`).
    pub allow_hosts: Vec<String>,
    /// Without a token, answer any `Host` (`--allow-remote`; a web page can then read the
    /// server through DNS rebinding).
    pub allow_remote: bool,
    /// Checkpoint files larger than this are refused, not read (`--max-checkpoint-mib`).
    pub max_checkpoint_bytes: u64,
    /// The heavy pool and batch size (`--heavy-workers`, `--heavy-queue`, `--max-batch-states`).
    pub heavy: heavy::HeavyLimits,
}

/// Checks the options that must hold before binding: a non-loopback address needs a token.
pub fn check_options(o: &ServeOptions) -> anyhow::Result<()> {
    anyhow::ensure!(o.models.is_dir(), "--models {}: not a directory", o.models.display());
    if !o.addr.ip().is_loopback() {
        anyhow::ensure!(
            o.token.as_deref().is_some_and(|t| !t.is_empty()),
            "binding {} (not loopback) needs --token: every /api and /explain request must then send `Authorization: Bearer <token>`",
            o.addr
        );
    }
    Ok(())
}

/// Loads the models, starts the watcher and serves until SIGINT/SIGTERM, then drains.
pub async fn serve(o: ServeOptions) -> anyhow::Result<()> {
    check_options(&o)?;
    let registry = Arc::new(registry::Registry::with_limit(o.models.clone(), o.max_checkpoint_bytes));
    {
        let r = registry.clone();
        tokio::task::spawn_blocking(move || r.refresh()).await?;
    }
    for f in registry.failures() {
        eprintln!("warning: {} not loaded: {}", f.file, f.error);
    }
    let mut state = AppState::with_limits(registry.clone(), o.token.clone(), o.heavy.clone());
    if o.token.is_none() && !o.allow_remote {
        state.allowed_hosts = Some(Arc::new(o.allow_hosts.clone()));
    }
    let jobs = state.jobs.clone();
    tokio::spawn(registry::watch(registry.clone(), o.poll));
    tokio::spawn(caches::purge_every(state.clone(), o.poll));
    let listener = tokio::net::TcpListener::bind(o.addr)
        .await
        .map_err(|e| anyhow::anyhow!("cannot listen on {}: {e}", o.addr))?;
    let local = listener.local_addr()?;
    eprintln!(
        "serving {} model(s) from {} on http://{local}/ (watching for new checkpoints every {} ms)",
        registry.list().len(),
        o.models.display(),
        o.poll.as_millis()
    );
    let grace = o.limits.shutdown_grace;
    connections::serve(listener, app(state), o.limits.clone(), async move {
        shutdown_signal().await;
        jobs.shutdown();
        eprintln!("shutting down: finishing requests in flight (at most {} s)", grace.as_secs_f64());
    })
    .await?;
    Ok(())
}

/// The benchmark baseline: a bare axum route answering "ok" (no middleware, no state).
pub async fn serve_baseline(addr: SocketAddr) -> anyhow::Result<()> {
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .map_err(|e| anyhow::anyhow!("cannot listen on {addr}: {e}"))?;
    eprintln!("serving the bare baseline route on http://{}/ok", listener.local_addr()?);
    let app = Router::new().route("/ok", get(|| async { "ok" }));
    axum::serve(listener, app).with_graceful_shutdown(shutdown_signal()).await?;
    Ok(())
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        if let Ok(mut s) = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            s.recv().await;
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! { _ = ctrl_c => {}, _ = term => {} }
}
