//! SAC and ProtoSAC hyperparameters. They are part of the checkpoint schema, so they live in
//! the torch-free crate (`inspector_explain::hyperparams`: SB3 / rl-zoo3 defaults, the paper's
//! Table 4, zoo YAML files and the one `--hp` override path); this module re-exports them
//! under the paths inspector-core has always used.

pub use crate::explain::hyperparams::*;
