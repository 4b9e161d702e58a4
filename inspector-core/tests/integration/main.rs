//! inspector-core's integration tests, one test binary (as ripgrep does): checkpoints, the
//! updates, ProtoSAC and distillation at tiny scale, and the torch-free forward against tch.
//! `common` holds the helpers they share.

mod common;

mod checkpoints;
mod distill;
mod explain_parity;
mod parallel_update;
mod protosac;
mod reference_update;
mod resume;
