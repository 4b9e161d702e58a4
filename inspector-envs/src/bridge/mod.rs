//! The Gymnasium bridge: any Gymnasium 1.4.0 env with Box spaces, run in a Python worker
//! process (`scripts/gym_worker.py`) driven over a length-prefixed binary protocol on its
//! stdin/stdout. [`GymBridge`] steps K copies in one worker as a batch; [`GymEnv`] is one copy
//! behind the [`crate::Env`] trait, and the handles of one id share a worker. Protocol, failure
//! handling and the `set_state` approximations: `docs/gym-bridge.md`.

mod batch;
mod env;
mod info;
mod options;
mod pool;
mod process;
mod wire;

pub use batch::GymBridge;
pub use env::GymEnv;
pub use info::EnvInfo;
pub use options::{default_worker_script, venv_dir, without_build_shim, BridgeOptions};

use crate::EnvError;

/// `make_env("gym:ID")` runs `ID` through the bridge even where a native port exists.
pub const FORCE_PREFIX: &str = "gym:";
/// The Python packages the bridge needs, as the setup installs them.
pub const PIP_REQUIREMENT: &str = "gymnasium[mujoco,box2d]==1.4.0";

fn bridge_err(env: &str, message: impl Into<String>) -> EnvError {
    EnvError::Bridge { env: env.to_string(), message: message.into() }
}
