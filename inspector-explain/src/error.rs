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
    /// A finite input whose computation leaves f32's range (a state of 1e38): the message
    /// names the quantity. Never answered with a made-up number.
    #[error("{0}")]
    Overflow(String),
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
    /// [`ExplainError::Overflow`] unless every value of `values` (the quantity `what`) is finite.
    pub fn check_finite(what: &str, values: &[f32]) -> Result<()> {
        match values.iter().position(|v| !v.is_finite()) {
            None => Ok(()),
            Some(i) => Err(ExplainError::Overflow(format!(
                "at this state {what}[{i}] is {}: the computation leaves f32's range, so there is no \
                 explanation to give (the state's values are far outside what the model was trained on)",
                values[i]
            ))),
        }
    }
}

pub type Result<T, E = ExplainError> = std::result::Result<T, E>;
