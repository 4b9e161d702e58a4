//! `protosac inspect`: a checkpoint's config and tensor shapes, as JSON.

use anyhow::Result;
use inspector_core::checkpoint;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct InspectArgs {
    #[arg(long)]
    model: PathBuf,
}

pub fn run(a: InspectArgs) -> Result<()> {
    let (config, tensors) = checkpoint::load(&a.model)?;
    let out = serde_json::json!({ "config": config, "tensors": checkpoint::tensor_shapes(&tensors) });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}
