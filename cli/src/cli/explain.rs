//! `protosac explain`: the per-state breakdown of `GET /explain`, without a server (the same
//! inspector-explain function produces both).

use anyhow::{Context, Result};
use inspector_core::envs::render::RgbImage;
use inspector_core::explain::{explain, Model};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct ExplainArgs {
    /// A checkpoint (.safetensors).
    #[arg(long)]
    model: PathBuf,
    /// The observation, comma-separated (e.g. 1,0,0.5).
    #[arg(long, required_unless_present = "state_file", conflicts_with = "state_file")]
    state: Option<super::args::Vector>,
    /// The observation from a file: a JSON array of numbers, or for image observations
    /// (CarRacing-v3) a PNG frame of the model's size, read as H × W × 3 values 0–255.
    #[arg(long)]
    state_file: Option<PathBuf>,
    /// List only the K heaviest prototypes.
    #[arg(long)]
    top: Option<usize>,
    /// The model id to print (default: the file name without extension).
    #[arg(long)]
    id: Option<String>,
}

pub fn run(a: ExplainArgs) -> Result<()> {
    anyhow::ensure!(a.top != Some(0), "--top must be at least 1");
    let state: Vec<f32> = match (&a.state, &a.state_file) {
        (Some(v), _) => v.as_f32(),
        (None, Some(path)) => read_state_file(path)?,
        (None, None) => anyhow::bail!("give --state or --state-file"),
    };
    let model = Model::load(&a.model)?;
    let id = a
        .id
        .unwrap_or_else(|| a.model.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default());
    let e = explain(&model, &id, &state, a.top)?;
    println!("{}", serde_json::to_string(&e)?);
    Ok(())
}

/// A state from a PNG frame (RGB, row-major: the layout of Gymnasium's image observations) or
/// a JSON array.
fn read_state_file(path: &Path) -> Result<Vec<f32>> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    if bytes.starts_with(b"\x89PNG") {
        let img = RgbImage::from_png(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        return Ok(img.data.iter().map(|&b| b as f32).collect());
    }
    let values: Vec<f64> = serde_json::from_slice(&bytes)
        .with_context(|| format!("{}: expected a PNG or a JSON array of numbers", path.display()))?;
    anyhow::ensure!(values.iter().all(|v| v.is_finite()), "{}: every value must be finite", path.display());
    Ok(values.into_iter().map(|v| v as f32).collect())
}
