//! The `protosac` command's subcommands as a library: `main.rs` parses into them, and the
//! `protosac-bench` binary (crate `bench/`) reuses the shared option types ([`cli::args`]) and
//! the hyperparameters `train` builds ([`cli::train::hyperparams`]) instead of copying them.

pub mod cli;
