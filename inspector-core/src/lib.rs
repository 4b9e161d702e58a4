//! inspector-core: everything of ProtoSAC Inspector that is not HTTP.
//!
//! - [`envs`]: Gymnasium-exact native environments (re-exported from `inspector-envs`);
//! - [`policy`]: the squashed Gaussian, the SAC actor and the twin critics;
//! - [`train`]: replay buffer, the SAC update (SB3 2.9 order) and the training loop;
//! - [`hyperparams`]: per-env defaults (paper Table 4, rl-zoo3 `sac.yml`) and zoo YAML files;
//! - [`checkpoint`]: safetensors checkpoints with a JSON config, written atomically;
//! - [`eval`]: the tch policies of a checkpoint and deterministic evaluation;
//! - [`explain`]: explanation math without libtorch (re-exported from `inspector-explain`);
//! - [`record`]: training recordings (MCAP for Foxglove, .rrd for Rerun) behind the `Recorder` interface.

pub use inspector_envs as envs;
pub use inspector_explain as explain;

pub mod checkpoint;
pub mod device;
pub mod error;
pub mod eval;
pub mod hyperparams;
pub mod policy;
pub mod record;
pub mod runtime;
pub mod train;

pub use error::CoreError;
