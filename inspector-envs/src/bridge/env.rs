//! [`GymEnv`]: one copy of a bridged env behind the [`Env`] trait, what [`crate::make_env`]
//! returns for ids without a native port (and for `gym:ID`). Gymnasium's own TimeLimit
//! truncates; a failed worker is an [`EnvError::Bridge`] from every call, never a panic; the
//! copy is removed from the shared worker when the handle drops.

use std::sync::Arc;

use super::bridge_err;
use super::info::EnvInfo;
use super::pool::{new_copy, SharedBridge};
use crate::render::RgbImage;
use crate::{BoxSpace, Env, EnvError, Step};

/// One copy of a bridged env behind the [`Env`] trait. Gymnasium's own TimeLimit truncates.
pub struct GymEnv {
    shared: Arc<SharedBridge>,
    index: u32,
    info: Arc<EnvInfo>,
    id: String,
}

impl GymEnv {
    /// A new copy of Gymnasium env `gym_id`, reported under `id` (`gym:Pendulum-v1` stays
    /// `gym:Pendulum-v1`, so checkpoints trained on it evaluate through the bridge again).
    /// Shares this process's worker for `gym_id` when one is running.
    pub fn make(gym_id: &str, id: &str) -> Result<Self, EnvError> {
        let (shared, index) = new_copy(gym_id)?;
        let info = shared.lock().shared_info();
        Ok(Self { shared, index, info, id: id.to_string() })
    }

    pub fn info(&self) -> &EnvInfo {
        &self.info
    }

    /// The process id of the worker this copy runs in.
    pub fn worker_pid(&self) -> u32 {
        self.shared.lock().worker_pid()
    }

    /// This copy's current frame.
    pub fn render(&self) -> Result<RgbImage, EnvError> {
        self.shared.lock().render(self.index)
    }
}

impl Env for GymEnv {
    fn id(&self) -> &str {
        &self.id
    }
    fn observation_space(&self) -> &BoxSpace {
        &self.info.observation_space
    }
    fn observation_shape(&self) -> Vec<usize> {
        self.info.obs_shape.clone()
    }
    fn action_space(&self) -> &BoxSpace {
        &self.info.action_space
    }
    fn reset(&mut self, seed: Option<u64>) -> Result<Vec<f32>, EnvError> {
        let mut obs = self.shared.lock().reset_indices(&[self.index], &[seed])?;
        obs.pop().ok_or_else(|| bridge_err(&self.id, "empty reset reply"))
    }
    /// A wrong-length action is padded with zeros / truncated, as the native envs tolerate it.
    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        let ad = self.info.action_space.dim();
        let mut a = action.to_vec();
        a.resize(ad, 0.0);
        let mut steps = self.shared.lock().step_indices(&[self.index], &[a])?;
        steps.pop().ok_or_else(|| bridge_err(&self.id, "empty step reply"))
    }
    fn state_names(&self) -> &'static [&'static str] {
        self.info.state_names
    }
    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        self.shared.lock().set_state(self.index, state)
    }
    fn state_from_obs(&self, obs: &[f32]) -> Result<Vec<f64>, EnvError> {
        self.shared.lock().state_from_obs(obs)
    }
    fn render_state(&self, state: &[f64]) -> Result<RgbImage, EnvError> {
        self.shared.lock().render_state(state)
    }
    fn render_obs(&self, obs: &[f32]) -> Result<RgbImage, EnvError> {
        self.shared.lock().render_obs(obs)
    }
    fn max_episode_steps(&self) -> usize {
        self.info.max_episode_steps.unwrap_or(usize::MAX)
    }
    /// Through the worker (`OP_SNAPSHOT`): exact for MuJoCo and classic-control envs,
    /// `Unsupported` for Box2D's.
    fn snapshot(&self) -> Result<Vec<u8>, EnvError> {
        self.shared.lock().snapshot(self.index)
    }
    fn restore(&mut self, snapshot: &[u8]) -> Result<(), EnvError> {
        self.shared.lock().restore(self.index, snapshot)
    }
}

impl Drop for GymEnv {
    fn drop(&mut self) {
        let mut b = self.shared.lock();
        if !b.is_dead() {
            let _ = b.remove_copy(self.index);
        }
    }
}
