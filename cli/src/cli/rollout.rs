//! `protosac rollout`: steps an env through a fixed action sequence (JSON list of action
//! vectors) and prints `{"obs", "reward", "terminated", "truncated"}` per step. Stops at the
//! end of the episode, as a Gymnasium user would.

use anyhow::{bail, Context, Result};
use inspector_core::envs::make_env;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct RolloutArgs {
    #[arg(long)]
    env: String,
    /// Seed of the reset (ignored for the initial state when --state is given).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Initial physical state, e.g. `theta,thetadot` (Pendulum) or `position,velocity` (MountainCar).
    #[arg(long)]
    pub state: Option<super::args::Vector>,
    /// JSON file holding a list of action vectors in env units, e.g. [[0.5], [-2.0]].
    #[arg(long)]
    actions: PathBuf,
}

pub fn run(a: RolloutArgs) -> Result<()> {
    let mut env = make_env(&a.env)?;
    let text =
        std::fs::read_to_string(&a.actions).with_context(|| format!("reading {}", a.actions.display()))?;
    let actions: Vec<Vec<f64>> = serde_json::from_str(&text).with_context(|| {
        format!("{}: expected a JSON list of action vectors like [[0.5], [-1.0]]", a.actions.display())
    })?;
    let dim = env.action_space().dim();
    for (i, act) in actions.iter().enumerate() {
        if act.len() != dim {
            bail!("{}: action {i} has {} values, {} takes {dim}", a.actions.display(), act.len(), a.env);
        }
    }
    env.reset(Some(a.seed))?;
    if let Some(s) = &a.state {
        env.set_state(&s.0)?;
    }
    let mut out = std::io::stdout().lock();
    for (i, act) in actions.iter().enumerate() {
        let act: Vec<f32> = act.iter().map(|&v| v as f32).collect();
        env.check_action(&act)?;
        let step = env.step(&act)?;
        use std::io::Write;
        serde_json::to_writer(&mut out, &step)?;
        writeln!(out)?;
        if step.terminated || step.truncated {
            if i + 1 < actions.len() {
                eprintln!(
                    "episode ended after {} steps; {} actions left unused",
                    i + 1,
                    actions.len() - i - 1
                );
            }
            break;
        }
    }
    Ok(())
}
