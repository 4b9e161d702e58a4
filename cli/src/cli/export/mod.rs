//! `protosac export`: the deterministic policy as ONNX with its explanation outputs
//! (inspector-explain's `onnx`), and `--hub DIR`, a Hugging Face model repository around it
//! ([`hub`]). docs/onnx-export.md says what the file holds.

pub mod hub;

use anyhow::{Context, Result};
use inspector_core::checkpoint::write_atomic;
use inspector_core::explain::{onnx, Model};
use std::path::{Path, PathBuf};

/// The ONNX file's name in a `--hub` directory when `--onnx` is not given.
pub const HUB_ONNX_NAME: &str = "policy.onnx";

#[derive(clap::Args)]
pub struct ExportArgs {
    /// A checkpoint (.safetensors).
    #[arg(long)]
    model: PathBuf,
    /// Write the deterministic policy as ONNX here (opset 17; for prototype models with the
    /// explanation outputs). With --hub and without --onnx: DIR/policy.onnx.
    #[arg(long, required_unless_present = "hub")]
    onnx: Option<PathBuf>,
    /// Lay out a Hugging Face model repository in DIR, ready for `huggingface-cli upload`: a
    /// README.md model card with rl-zoo3's metadata, the checkpoint, the ONNX file and
    /// results.json (nothing is uploaded).
    #[arg(long, value_name = "DIR")]
    hub: Option<PathBuf>,
    /// Deterministic episodes whose mean ± std the model card reports (rl-zoo3's
    /// `--n-eval-episodes`).
    #[arg(long, default_value_t = hub::DEFAULT_EVAL_EPISODES)]
    hub_eval_episodes: usize,
    /// Episode k of that evaluation is reset with seed `hub-eval-seed + k`.
    #[arg(long, default_value_t = 0)]
    hub_eval_seed: u64,
}

pub fn run(a: ExportArgs) -> Result<()> {
    if a.hub.is_some() {
        hub::check_episodes(a.hub_eval_episodes)?;
    }
    let model = Model::load(&a.model)?;
    let bytes = onnx::export(&model)?;
    let onnx_path = match (&a.onnx, &a.hub) {
        (Some(p), _) => p.clone(),
        (None, Some(dir)) => dir.join(HUB_ONNX_NAME),
        (None, None) => anyhow::bail!("give --onnx FILE or --hub DIR"),
    };
    write_atomic(&onnx_path, &bytes)?;
    println!(
        "wrote {} ({} KiB; outputs {})",
        onnx_path.display(),
        bytes.len().div_ceil(1024),
        onnx::output_names(&model).join(", ")
    );
    if let Some(dir) = &a.hub {
        let opts = hub::HubOptions { episodes: a.hub_eval_episodes, seed: a.hub_eval_seed };
        let card = hub::write(dir, &a.model, &model, &onnx_path, &bytes, &opts)?;
        println!("{}", card.summary());
    }
    Ok(())
}

/// The file name of `path`, as text, for the model card and the copies in the hub folder.
fn file_name(path: &Path) -> Result<String> {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .with_context(|| format!("{} has no file name", path.display()))
}
