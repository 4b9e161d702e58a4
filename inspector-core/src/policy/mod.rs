//! Policies and value functions, as separate concepts (SB3 style):
//! - [`squashed_gaussian`]: the tanh-squashed diagonal Gaussian and its log-prob;
//! - [`mlp`]: PyTorch-initialised linear layers and MLP stacks;
//! - [`actor`]: the SAC actor (MLP → mean, log std);
//! - [`critic`]: twin Q-networks evaluated as one batched ensemble.

pub mod actor;
pub mod critic;
pub mod mlp;
pub mod squashed_gaussian;
