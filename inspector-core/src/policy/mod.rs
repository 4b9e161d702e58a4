//! Policies and value functions, as separate concepts (SB3 style):
//! - [`squashed_gaussian`]: the tanh-squashed diagonal Gaussian and its log-prob;
//! - [`mlp`]: PyTorch-initialised linear layers and MLP stacks;
//! - [`actor`]: the SAC actor (MLP → mean, log std);
//! - [`critic`]: twin Q-networks evaluated as one batched ensemble;
//! - [`dense_stack`]: an MLP without autograd and its backward written out (the two-thread
//!   SAC update);
//! - [`proto_actor`]: the ProtoActor of ProtoSAC (eq. 8–11, 13–15);
//! - [`mixture_grad`]: the ProtoActor's mixture and losses with their backward written out (the
//!   two-thread ProtoSAC update);
//! - [`cnn`]: the CNN encoder of image observations (SB3's NatureCNN);
//! - [`encoders`]: ProtoSAC's state encoder f_s and action encoder f_a;
//! - [`gsde`]: generalised state-dependent exploration (SB3 semantics).

pub mod actor;
pub mod cnn;
pub mod critic;
pub mod dense_stack;
pub mod encoders;
pub mod gsde;
pub mod mixture_grad;
pub mod mlp;
pub mod proto_actor;
pub mod squashed_gaussian;
