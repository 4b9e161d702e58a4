//! `protosac explain`: the per-state breakdown of `GET /explain`, without a server (the same
//! inspector-explain function produces both).

use anyhow::Result;
use inspector_core::explain::{explain, Model};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct ExplainArgs {
    /// A checkpoint (.safetensors).
    #[arg(long)]
    model: PathBuf,
    /// The observation, comma-separated (e.g. 1,0,0.5).
    #[arg(long, allow_hyphen_values = true)]
    state: String,
    /// List only the K heaviest prototypes.
    #[arg(long)]
    top: Option<usize>,
    /// The model id to print (default: the file name without extension).
    #[arg(long)]
    id: Option<String>,
}

pub fn run(a: ExplainArgs) -> Result<()> {
    anyhow::ensure!(a.top != Some(0), "--top must be at least 1");
    let state: Vec<f32> = super::parse_vector(&a.state, "--state")?.into_iter().map(|v| v as f32).collect();
    let model = Model::load(&a.model)?;
    let id = a
        .id
        .unwrap_or_else(|| a.model.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default());
    let e = explain(&model, &id, &state, a.top)?;
    println!("{}", serde_json::to_string(&e)?);
    Ok(())
}
