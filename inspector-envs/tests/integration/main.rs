//! inspector-envs' integration tests, one binary (as ripgrep does): native envs against
//! Gymnasium's recorded episodes and frames, and the Gymnasium bridge against live workers.
//! Shared helpers are in `common`.

mod bridge;
mod common;
mod envs;
mod parity;
mod render;
