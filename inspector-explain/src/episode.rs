//! One explained episode: a deterministic rollout of a model on its env (the mean action, as
//! [`crate::evaluate`]: episode reset with `seed`, actions unscaled by the env's action space)
//! that keeps, per step, the state, the action and reward, and for prototype models the weights
//! P over all prototypes, the most active one and the action without it ([`proto_breakdown`],
//! the same numbers `GET /explain` gives). The episode's frames come from [`EpisodeFrames`]:
//! native envs render each step's state on demand, bridged envs' `rgb_array` frames are
//! captured from the worker during the rollout, image observations are their own frame.
//! The server's episode API (`GET /api/models/{id}/episode`) and `protosac video` read this.

use crate::breakdown::proto_breakdown;
use crate::cnn::ImageEncoderSpec;
use crate::error::{ExplainError, Result};
use crate::evaluate::Policy;
use crate::model::{Model, Net};
use inspector_envs::bridge::{GymEnv, FORCE_PREFIX};
use inspector_envs::{make_env, Env, RgbImage, NATIVE_ENV_IDS};
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicBool, Ordering};

/// The longest episode one rollout runs (the API's cap on `max_steps`; 2000 is twice the
/// longest paper env's time limit).
pub const MAX_EPISODE_STEPS: usize = 2000;

/// One step of an explained episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeStep {
    pub t: usize,
    /// The observation the policy acted on at step t.
    pub state: Vec<f32>,
    /// The deterministic action, in env units.
    pub action: Vec<f32>,
    /// The reward of this step's transition.
    pub reward: f64,
    /// The sum of the rewards of steps 0..=t (the last step's is the episode return).
    pub return_so_far: f64,
    /// P over all prototypes in index order (eq. 10; sim_i / Σ sim for a linear head); null
    /// for SAC.
    pub weights: Option<Vec<f32>>,
    pub most_active: Option<usize>,
    /// The action in env units with the most active prototype removed.
    pub action_without_most_active: Option<Vec<f32>>,
}

/// A whole explained episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    pub env_id: String,
    pub seed: u64,
    /// The step budget it ran under.
    pub max_steps: usize,
    pub length: usize,
    #[serde(rename = "return")]
    pub episode_return: f64,
    /// The env ended the episode (Gymnasium's `terminated`).
    pub terminated: bool,
    /// The time limit, or `max_steps`, cut it (Gymnasium's `truncated`).
    pub truncated: bool,
    /// 0 for SAC.
    pub n_prototypes: usize,
    pub steps: Vec<EpisodeStep>,
}

/// Where an episode's frames come from.
#[derive(Clone, Debug)]
pub enum EpisodeFrames {
    /// A native env: step t's frame is its renderer's image of step t's state.
    Rendered { env_id: String },
    /// Image observations: the observation is the frame.
    Observation(ImageEncoderSpec),
    /// A bridged env: the worker's `rgb_array` frame before each step, PNG-encoded (a 480 × 480
    /// MuJoCo frame is 0.7 MB raw, a 1000-step episode would hold 0.7 GB).
    Captured(Vec<Vec<u8>>),
    /// Not asked for.
    None,
}

impl EpisodeFrames {
    /// Whether there are frames to show.
    pub fn available(&self) -> bool {
        !matches!(self, EpisodeFrames::None)
    }

    /// Step t's frame; an error for a t outside the episode.
    pub fn frame(&self, episode: &Episode, t: usize) -> Result<RgbImage> {
        let step = episode.steps.get(t).ok_or_else(|| {
            ExplainError::invalid(format!(
                "step {t} is out of range: the episode has {} steps (0..{})",
                episode.length,
                episode.length.saturating_sub(1)
            ))
        })?;
        match self {
            EpisodeFrames::Rendered { env_id } => Ok(make_env(env_id)?.render_obs(&step.state)?),
            EpisodeFrames::Observation(spec) => Ok(spec.frame_to_rgb(&step.state)),
            EpisodeFrames::Captured(pngs) => {
                let png =
                    pngs.get(t).ok_or_else(|| ExplainError::invalid(format!("no frame for step {t}")))?;
                RgbImage::from_png(png).map_err(|e| ExplainError::invalid(format!("frame {t}: {e}")))
            }
            EpisodeFrames::None => Err(ExplainError::invalid("this episode was rolled out without frames")),
        }
    }

    /// Step t's frame as PNG (captured frames as they were encoded).
    pub fn frame_png(&self, episode: &Episode, t: usize) -> Result<Vec<u8>> {
        if let EpisodeFrames::Captured(pngs) = self {
            if let (Some(png), true) = (pngs.get(t), t < episode.length) {
                return Ok(png.clone());
            }
        }
        self.frame(episode, t)?.try_to_png().map_err(|e| ExplainError::invalid(format!("encoding PNG: {e}")))
    }
}

/// The env an episode runs on: a bridged one is kept as its concrete type, whose `render()`
/// gives the worker's `rgb_array` frame (the `Env` trait has no current-frame render).
enum RolloutEnv {
    Native(Box<dyn Env>),
    Bridged(GymEnv),
}

impl RolloutEnv {
    /// [`make_env`]'s rule: native ids natively, `gym:ID` and every other id through the bridge.
    fn open(env_id: &str) -> Result<Self> {
        if NATIVE_ENV_IDS.contains(&env_id) {
            return Ok(RolloutEnv::Native(make_env(env_id)?));
        }
        let gym_id = env_id.strip_prefix(FORCE_PREFIX).unwrap_or(env_id);
        Ok(RolloutEnv::Bridged(GymEnv::make(gym_id, env_id)?))
    }

    fn env(&mut self) -> &mut dyn Env {
        match self {
            RolloutEnv::Native(e) => e.as_mut(),
            RolloutEnv::Bridged(e) => e,
        }
    }
}

/// The step budget: `max_steps`, else the env's time limit, capped at [`MAX_EPISODE_STEPS`].
pub fn check_max_steps(max_steps: Option<usize>, time_limit: usize) -> Result<usize> {
    match max_steps {
        Some(n) if n == 0 || n > MAX_EPISODE_STEPS => Err(ExplainError::invalid(format!(
            "max_steps must be between 1 and {MAX_EPISODE_STEPS}, got {n}"
        ))),
        Some(n) => Ok(n),
        None => Ok(time_limit.min(MAX_EPISODE_STEPS)),
    }
}

/// Rolls out one deterministic episode of `model` on its env, reset with `seed`, for at most
/// `max_steps` steps (default: the env's time limit, capped at [`MAX_EPISODE_STEPS`]), with
/// its frames when `frames` is set. With `cancel`, the rollout stops with an error once the
/// flag is set (the server sets it when no request waits for the episode any more).
pub fn rollout_episode(
    model: &Model,
    seed: u64,
    max_steps: Option<usize>,
    frames: bool,
    cancel: Option<&AtomicBool>,
) -> Result<(Episode, EpisodeFrames)> {
    let env_id = model.info.env_id.clone();
    let mut handle = RolloutEnv::open(&env_id)?;
    let budget = check_max_steps(max_steps, handle.env().max_episode_steps())?;
    let (od, ad) = (model.obs_dim(), model.act_dim());
    {
        let env = handle.env();
        if env.observation_space().dim() != od || env.action_space().dim() != ad {
            return Err(ExplainError::invalid(format!(
                "the model has obs/act dims {od}/{ad}, {env_id} has {}/{}",
                env.observation_space().dim(),
                env.action_space().dim()
            )));
        }
    }
    let image = model.image_encoder().cloned();
    let capture = frames && image.is_none() && matches!(handle, RolloutEnv::Bridged(_));
    let mut captured = Vec::new();
    let mut obs = handle.env().reset(Some(seed))?;
    let mut steps = Vec::new();
    let (mut ret, mut terminated, mut truncated) = (0.0, false, false);
    while steps.len() < budget {
        if capture {
            if let RolloutEnv::Bridged(g) = &handle {
                let png = g.render()?.try_to_png();
                captured.push(png.map_err(|e| ExplainError::invalid(format!("encoding a frame: {e}")))?);
            }
        }
        let explained = explain_step(model, &obs)?;
        let env = handle.env();
        let action = env.action_space().unscale(&explained.action);
        let without = explained.without.map(|a| env.action_space().unscale(&a));
        let step = env.step(&action)?;
        ret += step.reward;
        steps.push(EpisodeStep {
            t: steps.len(),
            state: std::mem::replace(&mut obs, step.obs),
            action,
            reward: step.reward,
            return_so_far: ret,
            weights: explained.weights,
            most_active: explained.most_active,
            action_without_most_active: without,
        });
        if cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
            return Err(ExplainError::invalid("the episode's rollout was cancelled"));
        }
        if step.terminated || step.truncated {
            (terminated, truncated) = (step.terminated, step.truncated);
            break;
        }
    }
    // Stopped by the step budget before the env ended it: cut, as a time limit cuts.
    if !terminated && !truncated {
        truncated = true;
    }
    let episode = Episode {
        env_id: env_id.clone(),
        seed,
        max_steps: budget,
        length: steps.len(),
        episode_return: ret,
        terminated,
        truncated,
        n_prototypes: model.n_prototypes(),
        steps,
    };
    let frames = match (frames, image) {
        (false, _) => EpisodeFrames::None,
        (true, Some(spec)) => EpisodeFrames::Observation(spec),
        (true, None) if capture => EpisodeFrames::Captured(captured),
        (true, None) => EpisodeFrames::Rendered { env_id },
    };
    Ok((episode, frames))
}

/// The numbers of one step, the action and counterfactual in [-1, 1].
struct ExplainedStep {
    action: Vec<f32>,
    weights: Option<Vec<f32>>,
    most_active: Option<usize>,
    without: Option<Vec<f32>>,
}

/// The policy's deterministic action at `obs` (as evaluation takes it) and, for prototype
/// models, the breakdown's weights and counterfactual.
fn explain_step(model: &Model, obs: &[f32]) -> Result<ExplainedStep> {
    model.check_state(obs)?;
    match &model.net {
        Net::Sac(_) => {
            let action = model.deterministic_actions(obs, 1);
            ExplainError::check_finite("the action", &action)?;
            Ok(ExplainedStep { action, weights: None, most_active: None, without: None })
        }
        Net::Proto(net) => {
            let b = proto_breakdown(net, obs)?;
            Ok(ExplainedStep {
                action: b.action,
                weights: Some(b.output.weights),
                most_active: Some(b.most_active),
                without: Some(b.without_most_active),
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn fixture(name: &str) -> Model {
        let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/models").join(name);
        Model::load(&p).unwrap()
    }

    /// The episode is evaluation's episode (same return and length for the seed), the same
    /// twice, and every step carries the breakdown's numbers.
    #[test]
    fn an_episode_is_the_evaluation_episode_with_its_explanation() {
        let model = fixture("pendulum-protosac-seed0.safetensors");
        let (ep, frames) = rollout_episode(&model, 3, None, true, None).unwrap();
        let eval = crate::evaluate::evaluate(&model, "Pendulum-v1", 1, 3).unwrap();
        assert_eq!(ep.length, eval.lengths[0]);
        assert!((ep.episode_return - eval.returns[0]).abs() < 1e-9);
        assert_eq!((ep.length, ep.truncated, ep.terminated), (200, true, false));
        assert_eq!(ep, rollout_episode(&model, 3, None, false, None).unwrap().0);
        let last = ep.steps.last().unwrap();
        assert!((last.return_so_far - ep.episode_return).abs() < 1e-12);
        let e = crate::explain(&model, "m", &ep.steps[10].state, None).unwrap();
        assert_eq!(ep.steps[10].action, e.action);
        assert_eq!(ep.steps[10].most_active, e.most_active);
        assert_eq!(ep.steps[10].action_without_most_active, e.action_without_most_active);
        let w = ep.steps[10].weights.as_ref().unwrap();
        assert_eq!(w.len(), model.n_prototypes());
        assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-4);
        let img = frames.frame(&ep, 10).unwrap();
        assert_eq!((img.width, img.height), (500, 500));
        assert!(frames.frame(&ep, 200).is_err());
        // A shorter budget cuts the episode.
        let (short, _) = rollout_episode(&model, 3, Some(7), false, None).unwrap();
        assert_eq!((short.length, short.truncated), (7, true));
        assert_eq!(short.steps[..], ep.steps[..7]);
        assert!(rollout_episode(&model, 3, Some(0), false, None).is_err());
        assert!(rollout_episode(&model, 3, Some(MAX_EPISODE_STEPS + 1), false, None).is_err());
    }

    /// Through the bridge the frames are the worker's rgb_array images, captured during the
    /// rollout, and they show the episode's states.
    #[test]
    fn a_bridged_episode_captures_the_workers_frames() {
        let mut bridged = fixture("pendulum-protosac-seed0.safetensors");
        bridged.info.env_id = "gym:Pendulum-v1".into();
        let (ep, frames) = rollout_episode(&bridged, 2, Some(6), true, None).unwrap();
        assert!(matches!(&frames, EpisodeFrames::Captured(f) if f.len() == 6));
        // Gymnasium seeds its own generator (not the native port's): deterministic for a seed.
        let (again, _) = rollout_episode(&bridged, 2, Some(6), false, None).unwrap();
        assert_eq!(again, ep);
        let env = make_env("Pendulum-v1").unwrap();
        for t in [0, 5] {
            let shown = frames.frame(&ep, t).unwrap();
            let drawn = env.render_obs(&ep.steps[t].state).unwrap();
            let diff = shown.mean_abs_diff(&drawn).expect("same size");
            assert!(diff.iter().all(|d| *d < 2.0), "step {t}: {diff:?}");
            let png = frames.frame_png(&ep, t).unwrap();
            assert_eq!(RgbImage::from_png(&png).unwrap(), shown);
        }
    }

    #[test]
    fn a_sac_episode_has_no_prototype_fields() {
        let model = fixture("pendulum-sac-seed0.safetensors");
        let (ep, _) = rollout_episode(&model, 0, Some(5), false, None).unwrap();
        assert_eq!(ep.n_prototypes, 0);
        assert!(ep.steps.iter().all(|s| s.weights.is_none() && s.most_active.is_none()));
    }
}
