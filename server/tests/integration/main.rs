//! The server's integration tests, one test binary (as ripgrep does): `api` drives the router
//! in-process, `dashboard` and `schema` a real `protosac-serve` (with chromium, with
//! schemathesis), and `common` holds what they share. Nothing here links libtorch.

mod common;
#[path = "../../../tests/support/serve_process.rs"]
mod serve_process;

mod api;
mod bad_checkpoints;
mod dashboard;
mod episode;
mod hardening;
mod heavy_work;
mod schema;
mod sweeps;
mod watcher;
