//! Deterministic evaluation: E episodes as a batch. E env copies step in lockstep and the
//! policy takes one batched forward per env step. Episode i is reset with seed `seed + i`, so a
//! result depends only on the policy, the env and the seed. The trainer, `protosac eval`, the
//! fidelity metric, the pruning sweep and the reports all evaluate through here.

use crate::error::{ExplainError, Result};
use inspector_envs::{make_env, Env};
use serde::{Deserialize, Serialize};

/// A policy that maps observations to deterministic actions in [-1, 1].
pub trait Policy {
    fn obs_dim(&self) -> usize;
    fn act_dim(&self) -> usize;
    /// Deterministic actions for `n` observations laid out row-major in `obs`.
    fn deterministic_actions(&self, obs: &[f32], n: usize) -> Vec<f32>;
}

/// Returns of a deterministic evaluation.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct EvalResult {
    pub mean: f64,
    pub std: f64,
    pub returns: Vec<f64>,
    pub lengths: Vec<usize>,
}

impl EvalResult {
    pub fn from_returns(returns: Vec<f64>, lengths: Vec<usize>) -> Self {
        let (mean, std) = mean_std(&returns);
        Self { mean, std, returns, lengths }
    }
}

/// One deterministic evaluation during training: a row of the run's `evaluations.csv`, and
/// `config.evaluation` of its `best.safetensors` (the trainer writes it, every reader reads it).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Evaluation {
    /// Env steps of training when it ran.
    pub step: u64,
    pub mean: f64,
    pub std: f64,
    pub episodes: usize,
    /// Episode k was reset with seed `seed + k`.
    pub seed: u64,
    pub returns: Vec<f64>,
    pub lengths: Vec<usize>,
}

/// Mean and population standard deviation (NumPy's default, as SB3's `evaluate_policy`).
pub fn mean_std(xs: &[f64]) -> (f64, f64) {
    if xs.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

/// Checks an episode count against a documented maximum.
pub fn check_episodes(episodes: usize, max: usize) -> Result<()> {
    if episodes == 0 || episodes > max {
        return Err(ExplainError::invalid(format!("episodes must be between 1 and {max}, got {episodes}")));
    }
    Ok(())
}

/// Runs `episodes` deterministic episodes of `policy` on `env_id` as one batch.
pub fn evaluate(policy: &dyn Policy, env_id: &str, episodes: usize, seed: u64) -> Result<EvalResult> {
    rollout(policy, env_id, episodes, seed, |_| {})
}

/// As [`evaluate`], also returning every observation the policy acted on (row-major).
pub fn evaluate_collect(
    policy: &dyn Policy,
    env_id: &str,
    episodes: usize,
    seed: u64,
) -> Result<(EvalResult, Vec<f32>)> {
    let mut states = Vec::new();
    let r = rollout(policy, env_id, episodes, seed, |obs| states.extend_from_slice(obs))?;
    Ok((r, states))
}

/// The batched episode loop; `visit` sees each observation the policy acts on.
fn rollout(
    policy: &dyn Policy,
    env_id: &str,
    episodes: usize,
    seed: u64,
    mut visit: impl FnMut(&[f32]),
) -> Result<EvalResult> {
    if episodes == 0 {
        return Err(ExplainError::invalid("episodes must be at least 1"));
    }
    let mut envs: Vec<Box<dyn Env>> = (0..episodes).map(|_| make_env(env_id)).collect::<Result<_, _>>()?;
    let (od, ad) = (policy.obs_dim(), policy.act_dim());
    if envs[0].observation_space().dim() != od || envs[0].action_space().dim() != ad {
        return Err(ExplainError::invalid(format!(
            "policy has obs/act dims {od}/{ad}, {env_id} has {}/{}",
            envs[0].observation_space().dim(),
            envs[0].action_space().dim()
        )));
    }
    let mut obs: Vec<Vec<f32>> =
        envs.iter_mut().enumerate().map(|(i, e)| e.reset(Some(seed + i as u64))).collect::<Result<_, _>>()?;
    let mut returns = vec![0.0; episodes];
    let mut lengths = vec![0usize; episodes];
    let mut running: Vec<usize> = (0..episodes).collect();
    while !running.is_empty() {
        let flat: Vec<f32> = running.iter().flat_map(|&i| obs[i].iter().copied()).collect();
        visit(&flat);
        let actions = policy.deterministic_actions(&flat, running.len());
        let mut still = Vec::with_capacity(running.len());
        for (k, &i) in running.iter().enumerate() {
            let env = &mut envs[i];
            let a = env.action_space().unscale(&actions[k * ad..(k + 1) * ad]);
            let step = env.step(&a)?;
            returns[i] += step.reward;
            lengths[i] += 1;
            obs[i] = step.obs;
            if !(step.terminated || step.truncated) {
                still.push(i);
            }
        }
        running = still;
    }
    Ok(EvalResult::from_returns(returns, lengths))
}
