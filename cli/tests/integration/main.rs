//! The `protosac` binary's integration tests, one test binary (as ripgrep does): each module
//! drives the real binary (and, where it says so, a real `protosac-serve`), and `common` holds
//! the helpers they share.

mod clusters;
mod common;
#[path = "../../../tests/support/serve_process.rs"]
mod serve_process;

mod bad_checkpoints;
mod cli;
mod distill;
mod export_onnx;
mod gsde;
mod image_obs;
mod import_sb3;
mod learning;
mod numpy_reference;
mod recordings;
mod report;
mod resume;
mod server_live;
mod sweep;
mod video;
