//! inspector-explain: what can be computed from a checkpoint without libtorch, one
//! implementation each for the server, the CLI and the reports (inspector-core re-exports this
//! crate as `inspector_core::explain`).
//!
//! - [`model_file`]: the safetensors reader and the format-version check; [`model_id`]: the id
//!   a checkpoint is shown under;
//! - [`config`]: the checkpoint schema, typed; [`hyperparams`]: the SAC and ProtoSAC
//!   hyperparameters it stores and the one `--hp` override path;
//! - [`model`]: the pure-Rust forward (eq. 8–11), with [`cnn`] for image observations;
//!   [`evaluate`]: batched deterministic evaluation; [`episode`]: one explained episode with
//!   its frames;
//! - [`breakdown`]: the explanation of one state ([`breakdown_json`]: the same as JSON, fast);
//! - [`fidelity`]: the paper's metric (Table 3) and the checks beyond it; [`pruning`]: the
//!   pruning sweep (Figure 5);
//! - [`onnx`]: the deterministic policy and its explanation as an ONNX graph;
//! - [`gallery`]: prototype listings with source states, drift and images; [`plots`]: SVGs;
//! - [`report`]: batch fidelity reports (`protosac report`, `protosac reproduce`);
//! - [`sweep`]: `sweep.json`, the schema of a `protosac sweep` directory;
//! - [`video`]: videos of explained episodes (`protosac video`, the `--hub` replay GIF).

pub mod breakdown;
pub mod breakdown_json;
pub mod cnn;
pub mod config;
pub mod episode;
pub mod error;
pub mod evaluate;
pub mod fidelity;
pub mod gallery;
pub mod hyperparams;
pub mod model;
pub mod model_file;
pub mod model_id;
pub mod onnx;
pub mod plots;
pub mod pruning;
pub mod report;
pub mod sweep;
pub mod video;

pub use breakdown::{explain, Explanation};
pub use config::{Algo, CheckpointConfig};
pub use error::{ExplainError, Result};
pub use model::Model;
