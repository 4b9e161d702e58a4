//! `protosac import --sb3 model.zip --env ID --out DIR`: converts a Stable-Baselines3 SAC
//! `MlpPolicy` zip (vector observations, with or without gSDE) into our SAC checkpoint,
//! `DIR/agent.safetensors` (the name a `train` run's final model has, so `eval`, `serve`,
//! `distill --teacher` and `report` find it), with `DIR/import.json` saying where it came from.
//! [`sb3_zip`] reads the zip (through the venv's torch), [`sb3_sac`] maps it, [`error`] says
//! what went wrong. What maps to what and what is refused: docs/sb3-import.md.

pub mod error;
pub mod sb3_sac;
pub mod sb3_zip;

use error::{ImportError, Result};
use inspector_core::checkpoint;
use inspector_core::explain::Model;
use std::path::{Path, PathBuf};

/// The checkpoint an import writes, named as a `train` run's final model.
pub const CHECKPOINT_FILE: &str = "agent.safetensors";
/// Where the import says what it read and what it noted.
pub const IMPORT_RECORD_FILE: &str = "import.json";
/// rl-zoo3's VecNormalize statistics file (`--normalize`, saved beside the model).
const VECNORMALIZE_FILE: &str = "vecnormalize.pkl";

#[derive(clap::Args)]
pub struct ImportArgs {
    /// A Stable-Baselines3 SAC model zip (`model.save(...)`, or rl-zoo3's `ENV.zip`).
    #[arg(long, value_name = "MODEL.zip")]
    pub sb3: PathBuf,
    /// The Gymnasium env id the model was trained on, e.g. Pendulum-v1 (checked against the
    /// zip's observation and action spaces).
    #[arg(long)]
    pub env: String,
    /// Output directory: agent.safetensors and import.json (refused if it holds a checkpoint).
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(a: ImportArgs) -> anyhow::Result<()> {
    Ok(import(&a)?)
}

fn import(a: &ImportArgs) -> Result<()> {
    let target = a.out.join(CHECKPOINT_FILE);
    if target.exists() {
        return Err(ImportError::OutExists(target));
    }
    if let Some(stats) = vecnormalize_beside(&a.sb3) {
        return Err(ImportError::VecNormalize { zip: a.sb3.clone(), stats });
    }
    let zip = sb3_zip::read(&a.sb3)?;
    let env = inspector_core::envs::make_env(&a.env).map_err(|e| ImportError::EnvMismatch {
        env: a.env.clone(),
        message: format!("cannot make it: {e}"),
    })?;
    let imported = sb3_sac::convert(&zip, &a.env, env.observation_space(), env.action_space())?;
    std::fs::create_dir_all(&a.out).map_err(|e| {
        ImportError::Core(inspector_core::CoreError::Invalid(format!("{}: {e}", a.out.display())))
    })?;
    checkpoint::save(&target, &imported.tensors, &imported.config)?;
    // What eval, serve and report load it with must accept it; a failure here is our bug, and
    // the file is removed rather than left for them to refuse.
    if let Err(e) = Model::load(&target) {
        let _ = std::fs::remove_file(&target);
        return Err(ImportError::Core(e.into()));
    }
    let record = serde_json::json!({
        "source": a.sb3.canonicalize().unwrap_or_else(|_| a.sb3.clone()),
        "format": "stable-baselines3",
        "sb3_version": zip.sb3_version,
        "zip_entries": zip.files,
        "env_id": a.env,
        "checkpoint": CHECKPOINT_FILE,
        "notes": imported.notes,
    });
    let json = serde_json::to_string_pretty(&record).expect("a JSON value serialises");
    checkpoint::write_atomic(&a.out.join(IMPORT_RECORD_FILE), format!("{json}\n").as_bytes())?;
    let c = &imported.config;
    println!(
        "imported SB3 SAC ({}{}) for {}: actor {:?}, critics {} × {:?}, α {:.4}, {} env steps → {}",
        if c.hyperparams.use_sde { "gSDE, " } else { "" },
        zip.sb3_version.as_deref().map(|v| format!("stable-baselines3 {v}")).unwrap_or_default(),
        c.env_id,
        c.architecture.actor_net_arch,
        c.architecture.n_critics,
        c.architecture.critic_net_arch,
        c.ent_coef,
        c.step,
        target.display()
    );
    for note in &imported.notes {
        println!("note: {note}");
    }
    Ok(())
}

/// rl-zoo3's VecNormalize statistics where it puts them: beside the zip, or in the folder
/// named after it (`logs/sac/ENV_1/ENV.zip` with `logs/sac/ENV_1/ENV/vecnormalize.pkl`).
fn vecnormalize_beside(zip: &Path) -> Option<PathBuf> {
    let dir = zip.parent().map(|d| if d.as_os_str().is_empty() { Path::new(".") } else { d })?;
    let mut candidates = vec![dir.join(VECNORMALIZE_FILE)];
    if let Some(stem) = zip.file_stem() {
        candidates.push(dir.join(stem).join(VECNORMALIZE_FILE));
    }
    candidates.into_iter().find(|p| p.exists())
}
