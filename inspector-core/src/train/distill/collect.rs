//! The teacher (a frozen SAC actor) and the data it labels: deterministic episodes, half of
//! them with exploration noise, every visited state labelled with the teacher's deterministic
//! action and std; and the student's agreement with it on the states the student visits.

use super::net::to_vec;
use super::DistillHyperparams;
use crate::checkpoint::CheckpointConfig;
use crate::envs::make_env;
use crate::error::{CoreError, Result};
use crate::eval::{evaluate_collect, EvalResult, Policy};
use crate::policy::actor::SacActor;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use std::path::{Path, PathBuf};
use tch::{nn, Device, Tensor};

/// Episodes that run in lockstep while collecting (one batched teacher forward per step).
/// Each episode has its own reset seed and noise stream, so the data does not depend on it.
const COLLECT_ENVS: usize = 16;
/// Collection episode e is reset with seed `COLLECT_SEED_OFFSET + seed·COLLECT_SEED_STRIDE + e`,
/// away from the seeds 0, 1, … that evaluations use, so the student is not scored on the
/// exact start states it was fitted on.
const COLLECT_SEED_OFFSET: u64 = 1_000_000;
const COLLECT_SEED_STRIDE: u64 = 100_000;
/// SB3's epsilon added to the gSDE variance (the teacher's std under gSDE).
const SDE_VARIANCE_EPS: f64 = 1e-6;

/// The SAC teacher: its actor, frozen.
pub struct Teacher {
    pub path: PathBuf,
    pub config: CheckpointConfig,
    _vs: nn::VarStore,
    pub actor: SacActor,
    device: Device,
}

impl Teacher {
    /// Loads a `sac` checkpoint's actor through [`crate::eval::SacPolicy`].
    pub fn load(path: &Path, device: Device) -> Result<Self> {
        let crate::eval::SacPolicy { config, _vs: vs, actor, device } =
            crate::eval::SacPolicy::load(path, device)?;
        if actor.latent_pi.layers.is_empty() {
            return Err(CoreError::checkpoint(path, "the teacher's actor has no hidden layer to reuse"));
        }
        // The student reuses `latent_pi` on raw observations; a CNN in front is not carried over.
        if actor.features.is_some() {
            return Err(CoreError::checkpoint(
                path,
                "the teacher takes image observations (a CNN encoder); distilling those is not supported",
            ));
        }
        Ok(Self { path: path.to_path_buf(), config, _vs: vs, actor, device })
    }

    pub fn obs_dim(&self) -> usize {
        self.config.observation_space.dim()
    }

    pub fn act_dim(&self) -> usize {
        self.config.action_space.dim()
    }

    /// The actor's last hidden layer for observations [B, obs] (ReLU after every layer).
    pub fn latent(&self, obs: &Tensor) -> Tensor {
        tch::no_grad(|| self.actor.latent_pi.forward(&obs.to_device(self.device)))
    }

    /// Deterministic actions in [-1, 1] and the std of u (before tanh), both [B, A].
    pub fn act(&self, obs: &Tensor) -> (Tensor, Tensor) {
        tch::no_grad(|| {
            let obs = obs.to_device(self.device);
            let action = self.actor.mode(&obs);
            let std = match &self.actor.sde {
                None => self.actor.dist(&obs).log_std.exp(),
                // SB3 gSDE: var = φ(s)² · std² (+1e-6), φ = the last hidden layer.
                Some(sde) => {
                    let s = sde.log_std.exp();
                    let s = if sde.full_std { s } else { s.expand([-1, self.act_dim() as i64], false) };
                    (self.actor.latent_pi.forward(&obs).square().matmul(&s.square()) + SDE_VARIANCE_EPS)
                        .sqrt()
                }
            };
            (action, std)
        })
    }

    /// The teacher's latent_pi as encoder layers (ReLU after each): weight [out, in], bias.
    pub fn latent_layers(&self) -> Vec<(Tensor, Tensor)> {
        self.actor
            .latent_pi
            .layers
            .iter()
            .map(|l| (l.weight.detach().copy(), l.bias.detach().copy()))
            .collect()
    }
}

impl Policy for Teacher {
    fn obs_dim(&self) -> usize {
        Teacher::obs_dim(self)
    }
    fn act_dim(&self) -> usize {
        Teacher::act_dim(self)
    }
    fn deterministic_actions(&self, obs: &[f32], n: usize) -> Vec<f32> {
        let x = Tensor::from_slice(obs).view([n as i64, self.obs_dim() as i64]);
        to_vec(&self.act(&x).0)
    }
}

/// States visited by the teacher with their labels.
#[derive(Clone, Debug)]
pub struct DistillData {
    pub obs_dim: usize,
    pub act_dim: usize,
    /// N × obs, row-major.
    pub obs: Vec<f32>,
    /// The teacher's deterministic action on each state, N × A in [-1, 1].
    pub actions: Vec<f32>,
    /// The teacher's std of u on each state, N × A.
    pub stds: Vec<f32>,
    /// The collection step (0, 1, …, across episodes) at which each state was seen.
    pub steps: Vec<u64>,
    pub episodes: usize,
}

impl DistillData {
    pub fn len(&self) -> usize {
        self.steps.len()
    }
    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }
    pub fn state(&self, i: usize) -> &[f32] {
        &self.obs[i * self.obs_dim..(i + 1) * self.obs_dim]
    }
}

/// Runs the teacher on `env_id` until `hp.states` states are collected (the last episode may
/// stop early), see [`DistillHyperparams::explore_noise`].
pub fn collect(teacher: &Teacher, env_id: &str, hp: &DistillHyperparams, seed: u64) -> Result<DistillData> {
    let (od, ad) = (teacher.obs_dim(), teacher.act_dim());
    let probe = make_env(env_id)?;
    if probe.observation_space().dim() != od || probe.action_space().dim() != ad {
        return Err(CoreError::Invalid(format!("the teacher's spaces do not match {env_id}")));
    }
    let max_steps = probe.max_episode_steps().max(1);
    let mut data = DistillData {
        obs_dim: od,
        act_dim: ad,
        obs: Vec::with_capacity(hp.states * od),
        actions: Vec::with_capacity(hp.states * ad),
        stds: Vec::with_capacity(hp.states * ad),
        steps: Vec::with_capacity(hp.states),
        episodes: 0,
    };
    while data.len() < hp.states {
        let remaining = hp.states - data.len();
        let n_envs = remaining.div_ceil(max_steps).clamp(1, COLLECT_ENVS);
        struct Running {
            env: Box<dyn crate::envs::Env>,
            obs: Vec<f32>,
            rng: ChaCha8Rng,
            noisy: bool,
        }
        let mut running: Vec<Running> = (0..n_envs)
            .map(|k| {
                let e = (data.episodes + k) as u64;
                let mut env = make_env(env_id)?;
                let obs = env.reset(Some(COLLECT_SEED_OFFSET + seed * COLLECT_SEED_STRIDE + e))?;
                let rng = ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ e);
                Ok(Running { env, obs, rng, noisy: e % 2 == 1 })
            })
            .collect::<Result<_>>()?;
        data.episodes += n_envs;
        while !running.is_empty() && data.len() < hp.states {
            let flat: Vec<f32> = running.iter().flat_map(|r| r.obs.iter().copied()).collect();
            let x = Tensor::from_slice(&flat).view([running.len() as i64, od as i64]);
            let (a, s) = teacher.act(&x);
            let (a, s) = (to_vec(&a), to_vec(&s));
            let mut still = Vec::with_capacity(running.len());
            for (k, mut r) in running.into_iter().enumerate() {
                if data.len() >= hp.states {
                    break;
                }
                let label = &a[k * ad..(k + 1) * ad];
                data.steps.push(data.len() as u64);
                data.obs.extend_from_slice(&r.obs);
                data.actions.extend_from_slice(label);
                data.stds.extend_from_slice(&s[k * ad..(k + 1) * ad]);
                let mut behaviour = label.to_vec();
                if r.noisy {
                    if r.rng.gen::<f64>() < hp.random_action_prob {
                        behaviour.iter_mut().for_each(|v| *v = r.rng.gen_range(-1.0..=1.0));
                    } else {
                        for v in behaviour.iter_mut() {
                            let z: f64 = r.rng.sample(StandardNormal);
                            *v = (*v + (hp.explore_noise * z) as f32).clamp(-1.0, 1.0);
                        }
                    }
                }
                let step = r.env.step(&r.env.action_space().unscale(&behaviour))?;
                if !(step.terminated || step.truncated) {
                    r.obs = step.obs;
                    still.push(r);
                }
            }
            running = still;
        }
    }
    Ok(data)
}

/// Deterministic returns of `student` and the mean squared deviation (in [-1, 1], over action
/// dimensions) between its actions and `teacher`'s on the states the student visits.
pub fn teacher_agreement(
    student: &dyn Policy,
    teacher: &dyn Policy,
    env_id: &str,
    episodes: usize,
    seed: u64,
) -> Result<(EvalResult, f64)> {
    let (r, states) = evaluate_collect(student, env_id, episodes, seed)?;
    let n = states.len() / student.obs_dim();
    let a = student.deterministic_actions(&states, n);
    let b = teacher.deterministic_actions(&states, n);
    let mse = a.iter().zip(&b).map(|(x, y)| ((x - y) as f64).powi(2)).sum::<f64>() / a.len().max(1) as f64;
    Ok((r, mse))
}
