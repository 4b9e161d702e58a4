//! inspector-core: everything of ProtoSAC Inspector that is not HTTP.
//!
//! - [`envs`]: Gymnasium-exact native environments (re-exported from `inspector-envs`);
//! - [`policy`]: the squashed Gaussian, the SAC actor and the twin critics;
//! - [`train`]: replay buffer, the SAC update (SB3 2.9 order) and the training loop;
//! - [`hyperparams`]: per-env defaults (paper Table 4, rl-zoo3 `sac.yml`) and zoo YAML files;
//! - [`checkpoint`]: safetensors checkpoints with a JSON config, written atomically;
//! - [`eval`]: deterministic evaluation of a loaded model;
//! - [`record`]: training recordings (MCAP for Foxglove, .rrd for Rerun) behind the `Recorder` interface.

pub use inspector_envs as envs;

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
