//! Checkpoint files with tch tensors: one `.safetensors` file per checkpoint, tensors named
//! like a PyTorch state_dict (f32, little endian), and `__metadata__.config` holding a JSON
//! [`CheckpointConfig`], whose schema is inspector-explain's (`explain::config`).
//! `docs/checkpoint-format.md` is the normative description.
//!
//! Files are written atomically (temp file in the same directory, fsync, rename), so a reader
//! never sees half a checkpoint and a crash never destroys the previous one.

use crate::error::{CoreError, Result};
use crate::explain::model_file;
use safetensors::tensor::{Dtype, TensorView};
use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};
use tch::{Device, Kind, Tensor};

pub use crate::explain::config::{Algo, Architecture, CheckpointConfig, LayerSpec, FORMAT_VERSION};
pub use crate::explain::evaluate::Evaluation;

/// Tensors of a loaded checkpoint, by name, with the file they came from for error messages.
pub struct TensorMap {
    pub path: PathBuf,
    pub tensors: HashMap<String, Tensor>,
}

impl TensorMap {
    pub fn get(&self, name: &str) -> Result<&Tensor> {
        self.tensors
            .get(name)
            .ok_or_else(|| CoreError::checkpoint(&self.path, format!("missing tensor `{name}`")))
    }

    /// Copies tensor `name` into `dst` after checking its shape.
    pub fn copy_into(&self, name: &str, dst: &mut Tensor) -> Result<()> {
        let src = self.get(name)?;
        copy_checked(name, src, dst).map_err(|e| CoreError::checkpoint(&self.path, e.to_string()))
    }
}

/// `dst.copy_(src)` after checking that the shapes agree.
pub fn copy_checked(name: &str, src: &Tensor, dst: &mut Tensor) -> Result<()> {
    if src.size() != dst.size() {
        return Err(CoreError::Invalid(format!(
            "tensor `{name}` has shape {:?}, the model expects {:?}",
            src.size(),
            dst.size()
        )));
    }
    tch::no_grad(|| dst.copy_(src));
    Ok(())
}

/// Writes `tensors` and `config` to `path` atomically.
pub fn save(path: &Path, tensors: &[(String, Tensor)], config: &CheckpointConfig) -> Result<()> {
    write_atomic(path, &encode(path, tensors, config)?)
}

/// The safetensors bytes of a checkpoint (`path` only names the file in errors).
pub fn encode(path: &Path, tensors: &[(String, Tensor)], config: &CheckpointConfig) -> Result<Vec<u8>> {
    let mut data: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::with_capacity(tensors.len());
    for (name, t) in tensors {
        let t = t.detach().to_device(Device::Cpu).to_kind(Kind::Float).contiguous();
        let shape: Vec<usize> = t.size().iter().map(|&d| d as usize).collect();
        let numel: usize = shape.iter().product();
        let mut values = vec![0f32; numel];
        t.f_copy_data(&mut values, numel)?;
        let bytes = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        data.push((name.clone(), shape, bytes));
    }
    let views = data
        .iter()
        .map(|(name, shape, bytes)| {
            TensorView::new(Dtype::F32, shape.clone(), bytes)
                .map(|v| (name.clone(), v))
                .map_err(|e| CoreError::checkpoint(path, format!("tensor `{name}`: {e}")))
        })
        .collect::<Result<Vec<_>>>()?;
    let config_json = serde_json::to_string(config).map_err(|e| CoreError::Invalid(e.to_string()))?;
    let metadata =
        HashMap::from([("config".to_string(), config_json), ("format".to_string(), "pt".to_string())]);
    safetensors::serialize(views, &Some(metadata))
        .map_err(|e| CoreError::checkpoint(path, format!("serialising: {e}")))
}

/// Writes `bytes` to a temp file beside `path`, syncs it and renames it over `path`.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| CoreError::io(dir, e))?;
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(CoreError::io(path, e));
    }
    Ok(())
}

/// Reads only the config of a checkpoint (cheap: the header), checking the format version.
pub fn read_config(path: &Path) -> Result<CheckpointConfig> {
    let bytes = std::fs::read(path).map_err(|e| CoreError::io(path, e))?;
    parse_config(path, &bytes)
}

fn parse_config(path: &Path, bytes: &[u8]) -> Result<CheckpointConfig> {
    let value = model_file::read_config_json(path, bytes)?;
    serde_json::from_value(value).map_err(|e| CoreError::checkpoint(path, format!("config: {e}")))
}

/// Reads a checkpoint: its config and every tensor (as f32 CPU tensors).
pub fn load(path: &Path) -> Result<(CheckpointConfig, TensorMap)> {
    let bytes = std::fs::read(path).map_err(|e| CoreError::io(path, e))?;
    let config = parse_config(path, &bytes)?;
    let st = safetensors::SafeTensors::deserialize(&bytes)
        .map_err(|e| CoreError::checkpoint(path, model_file::describe(&e, &bytes)))?;
    let mut tensors = HashMap::new();
    for (name, view) in st.tensors() {
        if view.dtype() != Dtype::F32 {
            return Err(CoreError::checkpoint(
                path,
                format!("tensor `{name}` is {:?}, expected F32", view.dtype()),
            ));
        }
        let values: Vec<f32> =
            view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        let shape: Vec<i64> = view.shape().iter().map(|&d| d as i64).collect();
        tensors.insert(name, Tensor::from_slice(&values).view(shape.as_slice()));
    }
    Ok((config, TensorMap { path: path.to_path_buf(), tensors }))
}

/// Checks that a checkpoint holds the algorithm the caller can run.
pub fn expect_algo(path: &Path, config: &CheckpointConfig, algos: &[Algo]) -> Result<()> {
    if !algos.contains(&config.algo) {
        let names: Vec<&str> = algos.iter().map(|a| a.as_str()).collect();
        return Err(CoreError::checkpoint(
            path,
            format!("is a `{}` checkpoint; expected {}", config.algo, names.join(" or ")),
        ));
    }
    Ok(())
}

/// Names and shapes of a checkpoint's tensors, sorted (for `protosac inspect` and docs).
pub fn tensor_shapes(map: &TensorMap) -> BTreeMap<String, Vec<i64>> {
    map.tensors.iter().map(|(k, v)| (k.clone(), v.size())).collect()
}
