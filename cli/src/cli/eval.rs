//! `protosac eval`: mean ± std of deterministic episode returns of a checkpoint.

use anyhow::Result;
use inspector_core::checkpoint;
use inspector_core::device::parse_device;
use inspector_core::eval::{evaluate, load_policy};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct EvalArgs {
    #[arg(long)]
    model: PathBuf,
    #[arg(long, default_value_t = 30)]
    episodes: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print {"mean", "std", "returns"} as JSON.
    #[arg(long)]
    json: bool,
    #[arg(long, default_value = "cpu")]
    device: String,
}

pub fn run(a: EvalArgs) -> Result<()> {
    anyhow::ensure!(a.episodes >= 1, "--episodes must be at least 1");
    let device = parse_device(&a.device)?;
    // The checks every torch-free reader makes (config, non-finite tensors), so `eval` refuses
    // what `explain`, `report` and the server refuse, with the same message.
    inspector_core::explain::model::check_checkpoint(&a.model)?;
    let config = checkpoint::read_config(&a.model)?;
    let policy = load_policy(&a.model, device)?;
    let r = evaluate(policy.as_ref(), &config.env_id, a.episodes, a.seed)?;
    if a.json {
        println!("{}", serde_json::json!({ "mean": r.mean, "std": r.std, "returns": r.returns }));
    } else {
        println!(
            "{} {} step {}: {:.2} ± {:.2} over {} episodes (seed {})",
            config.env_id, config.algo, config.step, r.mean, r.std, a.episodes, a.seed
        );
    }
    Ok(())
}
