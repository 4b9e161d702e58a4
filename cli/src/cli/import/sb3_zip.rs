//! Reading a Stable-Baselines3 model zip: `scripts/sb3_zip_reader.py`, run with the managed
//! venv's Python (the Gymnasium bridge's interpreter), unzips it, loads `policy.pth` and
//! `pytorch_variables.pth` with torch (`weights_only`), unpickles the two spaces and writes the
//! tensors to a temporary safetensors file; this module runs it and types its answer.
//! Nothing here decides what is supported (that is [`super::sb3_sac`]).

use super::error::{ImportError, Result};
use inspector_core::envs::bridge::{without_build_shim, BridgeOptions};
use serde_json::{Map, Value};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use tch::Tensor;

/// `pytorch_variables.pth`'s tensors are stored under this prefix among the policy's.
pub const PYTORCH_VARIABLES: &str = "pytorch_variables.";

/// A space as the reader describes it: its class name, shape and (a Box's) float32 bounds.
#[derive(Clone, Debug)]
pub struct SpaceInfo {
    pub kind: String,
    pub shape: Vec<usize>,
    pub dtype: String,
    pub low: Option<Vec<f32>>,
    pub high: Option<Vec<f32>>,
}

/// SB3's `TrainFreq(frequency, unit)`; the reader gives it only where SB3 is importable.
#[derive(Clone, Debug)]
pub struct TrainFreq {
    pub frequency: i64,
    pub unit: String,
}

// The reader's JSON is read by hand (serde_json's Value): the cli crate has no serde derive.
fn floats(v: &Value) -> Option<Vec<f32>> {
    v.as_array()?.iter().map(|x| x.as_f64().map(|f| f as f32)).collect()
}

fn space_info(v: &Value) -> Option<SpaceInfo> {
    Some(SpaceInfo {
        kind: v.get("type")?.as_str()?.to_string(),
        shape: v
            .get("shape")?
            .as_array()?
            .iter()
            .map(|x| x.as_u64().map(|d| d as usize))
            .collect::<Option<_>>()?,
        dtype: v.get("dtype")?.as_str()?.to_string(),
        low: v.get("low").and_then(floats),
        high: v.get("high").and_then(floats),
    })
}

fn train_freq(v: &Value) -> Option<TrainFreq> {
    Some(TrainFreq { frequency: v.get("frequency")?.as_i64()?, unit: v.get("unit")?.as_str()?.to_string() })
}

/// An SB3 zip's contents, read.
pub struct Sb3Zip {
    pub path: PathBuf,
    pub sb3_version: Option<String>,
    /// The zip's entries (`data`, `policy.pth`, …).
    pub files: Vec<String>,
    /// `data` without its base64 pickles: SB3's readable fields.
    pub data: Map<String, Value>,
    pub observation_space: SpaceInfo,
    pub action_space: SpaceInfo,
    pub train_freq: Option<TrainFreq>,
    /// `policy.pth` under its state_dict names, `pytorch_variables.pth` under
    /// [`PYTORCH_VARIABLES`]`NAME`.
    pub tensors: HashMap<String, Tensor>,
}

/// Where the reader script is: `PROTOSAC_SB3_READER`, else this source tree's.
fn reader_script() -> PathBuf {
    if let Some(p) = std::env::var_os("PROTOSAC_SB3_READER").filter(|v| !v.is_empty()) {
        return PathBuf::from(p);
    }
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../scripts/sb3_zip_reader.py"))
}

/// The temporary tensors file, removed however the read ends.
struct TempFile(PathBuf);

impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Reads `zip` through the Python reader.
pub fn read(zip: &Path) -> Result<Sb3Zip> {
    let meta = std::fs::metadata(zip)
        .map_err(|e| ImportError::Zip { path: zip.to_path_buf(), message: format!("cannot read it: {e}") })?;
    if !meta.is_file() {
        return Err(ImportError::Zip { path: zip.to_path_buf(), message: "not a regular file".into() });
    }
    let python = BridgeOptions::default().python;
    if !python.exists() {
        return Err(ImportError::Reader(format!(
            "Python {} not found: reading an SB3 zip needs the managed venv's torch; run \
             scripts/setup-venv.sh (or set PROTOSAC_GYM_PYTHON)",
            python.display()
        )));
    }
    let script = reader_script();
    let tensors_file = TempFile(std::env::temp_dir().join(format!(
        "protosac-import-{}-{}.safetensors",
        std::process::id(),
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0)
    )));
    let mut cmd = Command::new(&python);
    cmd.arg(&script).arg(zip).arg(&tensors_file.0);
    without_build_shim(&mut cmd);
    let out =
        cmd.output().map_err(|e| ImportError::Reader(format!("cannot start {}: {e}", python.display())))?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        let stderr = String::from_utf8_lossy(&out.stderr);
        let last = stderr.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("no message");
        return Err(ImportError::Reader(format!(
            "{} {} exited with {}: {last}",
            python.display(),
            script.display(),
            out.status
        )));
    }
    let malformed = |what: &str| ImportError::Reader(format!("{} printed {what}", script.display()));
    let answer: Value =
        serde_json::from_str(stdout.trim()).map_err(|e| malformed(&format!("no JSON ({e})")))?;
    if let Some(kind) = answer.get("error").and_then(Value::as_str) {
        let message = answer.get("message").and_then(Value::as_str).unwrap_or("unreadable");
        return Err(ImportError::Zip { path: zip.to_path_buf(), message: format!("{message} ({kind})") });
    }
    let field = |name: &str| answer.get(name).ok_or_else(|| malformed(&format!("no `{name}`")));
    let data = field("data")?.as_object().cloned().ok_or_else(|| malformed("a `data` that is no object"))?;
    let files = field("files")?
        .as_array()
        .and_then(|a| a.iter().map(|f| f.as_str().map(str::to_string)).collect::<Option<Vec<_>>>())
        .ok_or_else(|| malformed("a `files` that is no list of names"))?;
    let observation_space =
        space_info(field("observation_space")?).ok_or_else(|| malformed("a bad observation_space"))?;
    let action_space = space_info(field("action_space")?).ok_or_else(|| malformed("a bad action_space"))?;
    let tensors = Tensor::read_safetensors(&tensors_file.0)
        .map_err(|e| ImportError::Reader(format!("the reader's tensors file: {e}")))?
        .into_iter()
        .collect();
    Ok(Sb3Zip {
        path: zip.to_path_buf(),
        sb3_version: answer.get("sb3_version").and_then(Value::as_str).map(str::to_string),
        files,
        data,
        observation_space,
        action_space,
        train_freq: answer.get("train_freq").and_then(train_freq),
        tensors,
    })
}
