//! Hyperparameters under SB3's names, as checkpoints store them (`config.hyperparams`,
//! `config.protosac`): SAC's ([`sac`]), ProtoSAC's own ([`proto`]), and the one override path
//! for zoo YAML files and `--hp KEY=VALUE` ([`overrides`]).

pub mod overrides;
pub mod proto;
pub mod sac;

pub use overrides::{apply_overrides, parse_override, set_field};
pub use proto::ProtoHyperparams;
pub use sac::{EntCoef, SacHyperparams};

/// ProtoSAC's discount on MountainCarContinuous-v0 (Table 4: 0.9999), see [`SacHyperparams::for_env_algo`].
pub const PROTOSAC_MOUNTAIN_CAR_GAMMA: f64 = 0.99;

/// Evaluations in a run of the env's default length: 20 points of a learning curve (paper
/// Figure 2). rl-zoo3's `--eval-freq` is 25k steps for its budgets of 1M and more; for our
/// shorter defaults that would evaluate a 20k-step Pendulum run never, and this gives 1000
/// (Pendulum), 2500 (MountainCar) and, for LunarLander's 500k, zoo's own 25k.
pub const EVALS_PER_DEFAULT_RUN: usize = 20;

/// `train --eval-freq`'s default: the env's `n_timesteps` over [`EVALS_PER_DEFAULT_RUN`].
pub fn default_eval_freq(hp: &SacHyperparams) -> usize {
    (hp.n_timesteps / EVALS_PER_DEFAULT_RUN).max(1)
}
