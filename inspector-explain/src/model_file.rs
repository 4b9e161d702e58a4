//! Reading checkpoint files without libtorch: the safetensors header, the format-version check
//! and f32 tensors. inspector-core's torch loader reads the header through here too, so there
//! is one reader of the file format (docs/checkpoint-format.md).

use crate::error::{ExplainError, Result};
use safetensors::tensor::Dtype;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The checkpoint format version this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;

/// One f32 tensor, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct F32Tensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// A checkpoint file read into memory: its config as JSON and its f32 tensors by name.
pub struct ModelFile {
    pub path: PathBuf,
    pub config: serde_json::Value,
    pub tensors: HashMap<String, F32Tensor>,
}

impl ModelFile {
    /// Reads `path`, keeping only the tensors for which `keep(name)` is true (the server needs
    /// a few kilobytes of a checkpoint that is mostly critics and optimiser state).
    pub fn read(path: &Path, keep: impl Fn(&str) -> bool) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| ExplainError::io(path, e))?;
        Self::parse(path, &bytes, keep)
    }

    pub fn parse(path: &Path, bytes: &[u8], keep: impl Fn(&str) -> bool) -> Result<Self> {
        let config = read_config_json(path, bytes)?;
        let st = safetensors::SafeTensors::deserialize(bytes)
            .map_err(|e| ExplainError::checkpoint(path, describe(&e, bytes)))?;
        let mut tensors = HashMap::new();
        for (name, view) in st.tensors() {
            if !keep(&name) {
                continue;
            }
            if view.dtype() != Dtype::F32 {
                return Err(ExplainError::checkpoint(
                    path,
                    format!("tensor `{name}` is {:?}, expected F32", view.dtype()),
                ));
            }
            let data =
                view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
            tensors.insert(name, F32Tensor { shape: view.shape().to_vec(), data });
        }
        Ok(Self { path: path.to_path_buf(), config, tensors })
    }

    /// Tensor `name`, checked to have `shape`.
    pub fn take(&mut self, name: &str, shape: &[usize]) -> Result<Vec<f32>> {
        let t = self
            .tensors
            .remove(name)
            .ok_or_else(|| ExplainError::checkpoint(&self.path, format!("missing tensor `{name}`")))?;
        if t.shape != shape {
            return Err(ExplainError::checkpoint(
                &self.path,
                format!("tensor `{name}` has shape {:?}, the config implies {:?}", t.shape, shape),
            ));
        }
        Ok(t.data)
    }

    /// Tensor `name` if present, checked to have `shape`.
    pub fn take_optional(&mut self, name: &str, shape: &[usize]) -> Result<Option<Vec<f32>>> {
        if self.tensors.contains_key(name) {
            self.take(name, shape).map(Some)
        } else {
            Ok(None)
        }
    }
}

/// The `__metadata__.config` JSON of a checkpoint, after checking the format version.
pub fn read_config_json(path: &Path, bytes: &[u8]) -> Result<serde_json::Value> {
    let (_, meta) = safetensors::SafeTensors::read_metadata(bytes)
        .map_err(|e| ExplainError::checkpoint(path, describe(&e, bytes)))?;
    let config = meta.metadata().as_ref().and_then(|m| m.get("config")).ok_or_else(|| {
        ExplainError::checkpoint(
            path,
            "no `config` in the safetensors __metadata__; not a protosac checkpoint",
        )
    })?;
    let value: serde_json::Value = serde_json::from_str(config)
        .map_err(|e| ExplainError::checkpoint(path, format!("config is not valid JSON: {e}")))?;
    let version = value.get("format_version").and_then(|v| v.as_u64());
    if version != Some(FORMAT_VERSION as u64) {
        return Err(ExplainError::checkpoint(
            path,
            format!(
                "format version {}, this build reads version {FORMAT_VERSION}",
                version.map(|v| v.to_string()).unwrap_or_else(|| "missing".into())
            ),
        ));
    }
    Ok(value)
}

/// Says in words what is wrong with a file safetensors refused.
pub fn describe(e: &safetensors::SafeTensorError, bytes: &[u8]) -> String {
    use safetensors::SafeTensorError as E;
    match e {
        E::HeaderTooSmall => format!("not a readable safetensors file: only {} bytes", bytes.len()),
        E::MetadataIncompleteBuffer | E::InvalidHeaderLength => {
            format!("truncated or corrupt: the file ({} bytes) is shorter than its header says", bytes.len())
        }
        E::InvalidHeader | E::InvalidHeaderStart | E::InvalidHeaderDeserialization | E::HeaderTooLarge => {
            "not a readable safetensors file: its header is not a safetensors JSON header".into()
        }
        other => format!("corrupt tensor data ({other:?})"),
    }
}
