//! The error type of inspector-explain.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum ExplainError {
    #[error(transparent)]
    Env(#[from] inspector_envs::EnvError),
    #[error("checkpoint {path}: {problem}")]
    Checkpoint { path: PathBuf, problem: String },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Hyperparameters that cannot be used; the message names the key and why.
    #[error("hyperparameters: {0}")]
    Hyperparams(String),
    /// Input that a caller (a user, a request) got wrong; the message says what and why.
    #[error("{0}")]
    Invalid(String),
}

impl ExplainError {
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        ExplainError::Io { path: path.into(), source }
    }
    pub fn checkpoint(path: impl Into<PathBuf>, problem: impl Into<String>) -> Self {
        ExplainError::Checkpoint { path: path.into(), problem: problem.into() }
    }
    pub fn invalid(message: impl Into<String>) -> Self {
        ExplainError::Invalid(message.into())
    }
}

pub type Result<T, E = ExplainError> = std::result::Result<T, E>;
