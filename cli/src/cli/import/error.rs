//! [`ImportError`]: why `protosac import` could not convert a model, one variant per kind of
//! problem, each message naming the file and what to do.

use inspector_core::CoreError;
use std::fmt;
use std::path::PathBuf;

/// Why an import failed. Every variant's message is one line.
#[derive(Debug)]
pub enum ImportError {
    /// The Python reader (scripts/sb3_zip_reader.py) could not run or gave no answer.
    Reader(String),
    /// The zip is not a readable SB3 model: not a zip, corrupt, no `data` or `policy.pth`.
    Zip { path: PathBuf, message: String },
    /// A readable SB3 model that our checkpoints cannot hold: another algorithm, a CNN or
    /// multi-input policy, an activation or option our SAC forward does not compute.
    Unsupported { path: PathBuf, what: String },
    /// rl-zoo3's VecNormalize statistics beside the zip: the policy expects normalised
    /// observations, which our checkpoints do not apply.
    VecNormalize { zip: PathBuf, stats: PathBuf },
    /// `--env` does not fit the zip's observation or action space.
    EnvMismatch { env: String, message: String },
    /// `--out` already holds a checkpoint (nothing is overwritten).
    OutExists(PathBuf),
    /// Building the env, or writing or re-reading the checkpoint.
    Core(CoreError),
}

impl fmt::Display for ImportError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ImportError::Reader(m) => write!(f, "reading the SB3 zip: {m}"),
            ImportError::Zip { path, message } => write!(f, "{}: {message}", path.display()),
            ImportError::Unsupported { path, what } => {
                write!(f, "{}: not supported: {what}", path.display())
            }
            ImportError::VecNormalize { zip, stats } => write!(
                f,
                "{}: VecNormalize statistics at {}: this policy acts on normalised observations, and our \
                 checkpoints feed the env's raw observations (observation_normalization `none`), so the \
                 imported model would act wrongly; import a model trained without `normalize`",
                zip.display(),
                stats.display()
            ),
            ImportError::EnvMismatch { env, message } => write!(f, "--env {env}: {message}"),
            ImportError::OutExists(p) => {
                write!(f, "{} already exists; choose another --out (nothing was overwritten)", p.display())
            }
            ImportError::Core(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for ImportError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            ImportError::Core(e) => Some(e),
            _ => None,
        }
    }
}

impl From<CoreError> for ImportError {
    fn from(e: CoreError) -> Self {
        ImportError::Core(e)
    }
}

pub type Result<T> = std::result::Result<T, ImportError>;
