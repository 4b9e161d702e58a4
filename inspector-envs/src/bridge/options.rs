//! Where the worker comes from: the managed venv's interpreter, the worker script, the
//! request timeout, and a worker environment without the build-time PYTHONPATH shim.

use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

const TORCH_VERSION: &str = "2.13.0";
const DEFAULT_TIMEOUT_S: f64 = 30.0;

/// The managed venv: `PROTOSAC_VENV`, else `~/.cache/protosac/torch-2.13.0` (what
/// `scripts/setup-venv.sh` creates and prints).
pub fn venv_dir() -> PathBuf {
    if let Some(v) = std::env::var_os("PROTOSAC_VENV").filter(|v| !v.is_empty()) {
        return PathBuf::from(v);
    }
    let home = std::env::var_os("HOME").map(PathBuf::from).unwrap_or_else(|| PathBuf::from("/root"));
    home.join(".cache/protosac").join(format!("torch-{TORCH_VERSION}"))
}

/// Where the worker script is: `PROTOSAC_GYM_WORKER`, else `scripts/gym_worker.py` of this
/// source tree (fixed at build time).
pub fn default_worker_script() -> PathBuf {
    if let Some(p) = std::env::var_os("PROTOSAC_GYM_WORKER").filter(|v| !v.is_empty()) {
        return PathBuf::from(p);
    }
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../scripts/gym_worker.py"))
}

/// Removes the build-time shim (`scripts/pyshim`, which `.cargo/config.toml` puts on
/// PYTHONPATH so that torch-sys's build finds the managed venv) from a worker's PYTHONPATH:
/// it would mix the managed venv's packages into whatever interpreter runs the worker, and
/// hide a package that interpreter lacks. Any other PYTHONPATH entry of the user's stays.
pub fn without_build_shim(cmd: &mut Command) {
    let Some(path) = std::env::var_os("PYTHONPATH") else { return };
    let is_shim =
        |p: &PathBuf| p.file_name().is_some_and(|n| n == "pyshim") && p.join("sitecustomize.py").is_file();
    let kept: Vec<PathBuf> = std::env::split_paths(&path).filter(|p| !is_shim(p)).collect();
    match std::env::join_paths(&kept) {
        Ok(joined) if !kept.is_empty() => {
            cmd.env("PYTHONPATH", joined);
        }
        _ => {
            cmd.env_remove("PYTHONPATH");
        }
    }
}

/// How to start a worker.
#[derive(Clone, Debug)]
pub struct BridgeOptions {
    /// The interpreter: `PROTOSAC_GYM_PYTHON`, else the venv's `bin/python`.
    pub python: PathBuf,
    pub script: PathBuf,
    /// The longest wait for any one answer (start-up included) before the worker is killed.
    pub timeout: Duration,
}

impl Default for BridgeOptions {
    fn default() -> Self {
        let python = std::env::var_os("PROTOSAC_GYM_PYTHON")
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
            .unwrap_or_else(|| venv_dir().join("bin/python"));
        let secs = std::env::var("PROTOSAC_GYM_TIMEOUT_S")
            .ok()
            .and_then(|s| s.parse::<f64>().ok())
            .filter(|s| s.is_finite() && *s > 0.0)
            .unwrap_or(DEFAULT_TIMEOUT_S);
        Self { python, script: default_worker_script(), timeout: Duration::from_secs_f64(secs) }
    }
}
