//! [`GymBridge`]: one worker running K copies of a Gymnasium env, reset and stepped as a batch
//! in one round trip (or a chosen subset of copies), plus rendering and state restoration.

use std::sync::Arc;

use super::bridge_err;
use super::info::EnvInfo;
use super::options::BridgeOptions;
use super::process::Worker;
use super::wire::{
    put_f32s, put_f64s, put_u32, worker_error, ReplyReader, OP_ADD, OP_DEBUG, OP_HELLO, OP_REMOVE, OP_RENDER,
    OP_RENDER_STATE, OP_RESET, OP_RESTORE, OP_SET_STATE, OP_SNAPSHOT, OP_STATE_FROM_OBS, OP_STEP,
};
use crate::render::RgbImage;
use crate::{EnvError, Step};

/// One worker running K copies of a Gymnasium env, stepped as a batch.
pub struct GymBridge {
    worker: Worker,
    info: Arc<EnvInfo>,
    copies: Vec<u32>,
}

impl GymBridge {
    /// Starts a worker with `copies` copies of `id` (default [`BridgeOptions`]).
    pub fn spawn(id: &str, copies: usize) -> Result<Self, EnvError> {
        Self::spawn_with(id, copies, &BridgeOptions::default())
    }

    pub fn spawn_with(id: &str, copies: usize, opts: &BridgeOptions) -> Result<Self, EnvError> {
        if id.is_empty() {
            return Err(EnvError::UnknownEnv(id.to_string()));
        }
        let mut worker = Worker::spawn(id, opts)?;
        let mut body = vec![OP_HELLO];
        put_u32(&mut body, id.len() as u32);
        body.extend_from_slice(id.as_bytes());
        put_u32(&mut body, copies.max(1) as u32);
        let reply = match worker.request("hello", &body)? {
            Ok(r) => r,
            Err((kind, text)) => return Err(worker_error(id, kind, text, "make")),
        };
        let info = EnvInfo::from_hello(&reply, id)?;
        Ok(Self { worker, info: Arc::new(info), copies: (0..copies.max(1) as u32).collect() })
    }

    pub fn info(&self) -> &EnvInfo {
        &self.info
    }
    /// The same info, shared: each [`super::GymEnv`] handle keeps one.
    pub(super) fn shared_info(&self) -> Arc<EnvInfo> {
        self.info.clone()
    }
    /// The number of env copies [`GymBridge::reset`] and [`GymBridge::step`] drive.
    pub fn num_envs(&self) -> usize {
        self.copies.len()
    }
    /// The worker's process id.
    pub fn worker_pid(&self) -> u32 {
        self.worker.pid()
    }
    /// Whether the worker has failed for good.
    pub fn is_dead(&self) -> bool {
        self.worker.is_dead()
    }

    fn call(&mut self, what: &str, body: &[u8]) -> Result<Vec<u8>, EnvError> {
        match self.worker.request(what, body)? {
            Ok(r) => Ok(r),
            Err((kind, text)) => Err(worker_error(&self.info.id, kind, text, what)),
        }
    }

    /// Resets every copy; `seeds[i]` as Gymnasium's `reset(seed=...)`.
    pub fn reset(&mut self, seeds: &[Option<u64>]) -> Result<Vec<Vec<f32>>, EnvError> {
        let idx = self.copies.clone();
        if seeds.len() != idx.len() {
            return Err(bridge_err(&self.info.id, format!("{} seeds for {} copies", seeds.len(), idx.len())));
        }
        self.reset_indices(&idx, seeds)
    }

    /// Steps every copy with its action (env units); Gymnasium's TimeLimit sets `truncated`.
    pub fn step(&mut self, actions: &[Vec<f32>]) -> Result<Vec<Step>, EnvError> {
        let idx = self.copies.clone();
        self.step_indices(&idx, actions)
    }

    /// Resets the copies `indices`.
    pub fn reset_indices(
        &mut self,
        indices: &[u32],
        seeds: &[Option<u64>],
    ) -> Result<Vec<Vec<f32>>, EnvError> {
        let mut body = vec![OP_RESET];
        put_u32(&mut body, indices.len() as u32);
        for (&i, s) in indices.iter().zip(seeds) {
            put_u32(&mut body, i);
            body.push(s.is_some() as u8);
            body.extend_from_slice(&s.unwrap_or(0).to_le_bytes());
        }
        let reply = self.call("reset", &body)?;
        let od = self.info.observation_space.dim();
        let mut r = ReplyReader::new(&reply, &self.info.id);
        (0..indices.len()).map(|_| r.f32s(od)).collect()
    }

    /// Steps the copies `indices`, one action each.
    pub fn step_indices(&mut self, indices: &[u32], actions: &[Vec<f32>]) -> Result<Vec<Step>, EnvError> {
        let ad = self.info.action_space.dim();
        if actions.len() != indices.len() {
            return Err(bridge_err(
                &self.info.id,
                format!("{} actions for {} copies", actions.len(), indices.len()),
            ));
        }
        let mut body = vec![OP_STEP];
        put_u32(&mut body, indices.len() as u32);
        indices.iter().for_each(|&i| put_u32(&mut body, i));
        for a in actions {
            if a.len() != ad {
                return Err(EnvError::ActionDim { env: self.info.id.clone(), got: a.len(), expected: ad });
            }
            put_f32s(&mut body, a);
        }
        let reply = self.call("step", &body)?;
        let (n, od) = (indices.len(), self.info.observation_space.dim());
        let mut r = ReplyReader::new(&reply, &self.info.id);
        let obs = r.f32s(n * od)?;
        let rewards = r.f64s(n)?;
        let term = r.take(n)?.to_vec();
        let trunc = r.take(n)?.to_vec();
        Ok((0..n)
            .map(|k| Step {
                obs: obs[k * od..(k + 1) * od].to_vec(),
                reward: rewards[k],
                terminated: term[k] != 0,
                truncated: trunc[k] != 0,
            })
            .collect())
    }

    /// Copy `index`'s current frame (`render_mode="rgb_array"`).
    pub fn render(&mut self, index: u32) -> Result<RgbImage, EnvError> {
        let mut body = vec![OP_RENDER];
        put_u32(&mut body, index);
        let reply = self.call("render", &body)?;
        ReplyReader::new(&reply, &self.info.id).image()
    }

    /// Copy `index`'s whole state as opaque bytes (the worker's pickle: MuJoCo's `MjData`, the
    /// env's `np_random`, TimeLimit's step count; other envs pickled whole), for
    /// [`crate::Env::snapshot`]. Envs that cannot be pickled (Box2D) are `Unsupported`.
    pub fn snapshot(&mut self, index: u32) -> Result<Vec<u8>, EnvError> {
        let mut body = vec![OP_SNAPSHOT];
        put_u32(&mut body, index);
        self.call("snapshot", &body)
    }

    /// Puts copy `index` back into the state [`Self::snapshot`] gave.
    pub fn restore(&mut self, index: u32, snapshot: &[u8]) -> Result<(), EnvError> {
        let mut body = vec![OP_RESTORE];
        put_u32(&mut body, index);
        put_u32(&mut body, snapshot.len() as u32);
        body.extend_from_slice(snapshot);
        self.call("restore", &body).map(|_| ())
    }

    /// Restores copy `index` to a physical state ([`EnvInfo::state_names`]) and returns its
    /// observation; the episode's step count restarts at 0.
    pub fn set_state(&mut self, index: u32, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        self.check_state(state)?;
        let mut body = vec![OP_SET_STATE];
        put_u32(&mut body, index);
        put_u32(&mut body, state.len() as u32);
        put_f64s(&mut body, state);
        let reply = self.call("set_state", &body)?;
        ReplyReader::new(&reply, &self.info.id).f32s(self.info.observation_space.dim())
    }

    /// The physical state behind an observation (approximate for MuJoCo, see the docs).
    pub fn state_from_obs(&mut self, obs: &[f32]) -> Result<Vec<f64>, EnvError> {
        let od = self.info.observation_space.dim();
        if obs.len() != od {
            return Err(EnvError::ObsDim { env: self.info.id.clone(), got: obs.len(), expected: od });
        }
        let mut body = vec![OP_STATE_FROM_OBS];
        put_u32(&mut body, obs.len() as u32);
        put_f32s(&mut body, obs);
        let reply = self.call("state_from_obs", &body)?;
        let mut r = ReplyReader::new(&reply, &self.info.id);
        let n = r.u32()? as usize;
        r.f64s(n)
    }

    /// Renders a physical state in a scratch copy (no episode is disturbed).
    pub fn render_state(&mut self, state: &[f64]) -> Result<RgbImage, EnvError> {
        self.check_state(state)?;
        let mut body = vec![OP_RENDER_STATE];
        put_u32(&mut body, state.len() as u32);
        put_f64s(&mut body, state);
        let reply = self.call("render_state", &body)?;
        ReplyReader::new(&reply, &self.info.id).image()
    }

    /// Renders the state behind an observation; image observations are their own frame.
    pub fn render_obs(&mut self, obs: &[f32]) -> Result<RgbImage, EnvError> {
        let od = self.info.observation_space.dim();
        if obs.len() != od {
            return Err(EnvError::ObsDim { env: self.info.id.clone(), got: obs.len(), expected: od });
        }
        if self.info.is_image() {
            let s = &self.info.obs_shape;
            return Ok(RgbImage::from_frame(s[0], s[1], s[2], obs));
        }
        let state = self.state_from_obs(obs)?;
        self.render_state(&state)
    }

    fn check_state(&self, state: &[f64]) -> Result<(), EnvError> {
        let names = self.info.state_names;
        if !self.info.set_state_supported {
            return Err(EnvError::Unsupported {
                env: self.info.id.clone(),
                reason: self.info.set_state_note.clone(),
            });
        }
        if state.len() != names.len() {
            return Err(EnvError::StateDim {
                env: self.info.id.clone(),
                got: state.len(),
                expected: names.len(),
                names: names.join(", "),
            });
        }
        if let Some(&v) = state.iter().find(|v| !v.is_finite()) {
            return Err(EnvError::NotFinite { env: self.info.id.clone(), what: "state".into(), value: v });
        }
        Ok(())
    }

    /// Adds one env copy (reset without a seed) and returns its index.
    pub fn add_copy(&mut self) -> Result<u32, EnvError> {
        let mut body = vec![OP_ADD];
        put_u32(&mut body, 1);
        let reply = self.call("add", &body)?;
        let i = ReplyReader::new(&reply, &self.info.id).u32()?;
        self.copies.push(i);
        Ok(i)
    }

    /// Closes copy `index`.
    pub fn remove_copy(&mut self, index: u32) -> Result<(), EnvError> {
        self.copies.retain(|&i| i != index);
        let mut body = vec![OP_REMOVE];
        put_u32(&mut body, index);
        self.call("remove", &body).map(|_| ())
    }

    /// Test hooks: 0 makes the worker raise, 1 makes it hang, 2 makes it exit hard.
    #[doc(hidden)]
    pub fn debug(&mut self, kind: u8) -> Result<(), EnvError> {
        self.call("debug", &[OP_DEBUG, kind]).map(|_| ())
    }
}
