//! One module per subcommand.

pub mod args;
pub mod distill;
pub mod eval;
pub mod explain;
pub mod export;
pub mod import;
pub mod inspect;
pub mod report;
pub mod reproduce;
pub mod rollout;
pub mod serve;
pub mod sweep;
pub mod train;
pub mod utc;
pub mod video;
