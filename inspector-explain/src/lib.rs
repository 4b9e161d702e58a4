//! inspector-explain: what can be computed from a checkpoint without libtorch — reading the
//! file, the deterministic policy, and the explanation math the server, the CLI and the
//! reports share (one implementation each; inspector-core re-exports this crate as
//! `inspector_core::explain`).
//!
//! - [`model_file`]: the safetensors reader and the format-version check;
//! - [`model_id`]: the id a checkpoint is shown under (server and reports alike);
//! - [`config`]: the checkpoint schema (`__metadata__.config`), typed; [`hyperparams`]: the
//!   SAC and ProtoSAC hyperparameters it stores, and the one override path for `--hp`;
//! - [`cnn`]: the CNN encoder of image observations (spec and forward);
//! - [`model`]: a pure-Rust forward over the checkpoint's interpretable tensors (eq. 8–11);
//! - [`evaluate`]: batched deterministic evaluation;
//! - [`breakdown`]: the explanation of one state ([`breakdown_json`]: the same as JSON, fast);
//! - [`fidelity`]: the paper's fidelity metric (Table 3), deletion/insertion curves, the
//!   top-k vs bottom-k gap and the randomisation check;
//! - [`pruning`]: the pruning sweep (Figure 5);
//! - [`gallery`]: prototype listings with source states, drift and images;
//! - [`plots`]: SVG plots.

pub mod breakdown;
pub mod breakdown_json;
pub mod cnn;
pub mod config;
pub mod error;
pub mod evaluate;
pub mod fidelity;
pub mod gallery;
pub mod hyperparams;
pub mod model;
pub mod model_file;
pub mod model_id;
pub mod plots;
pub mod pruning;
pub mod report;

pub use breakdown::{explain, Explanation};
pub use config::{Algo, CheckpointConfig};
pub use error::{ExplainError, Result};
pub use model::Model;
