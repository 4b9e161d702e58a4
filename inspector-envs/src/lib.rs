//! Environments with Gymnasium 1.4.0 semantics.
//!
//! The [`Env`] trait mirrors Gymnasium's API (`reset(seed) -> obs`,
//! `step(action) -> (obs, reward, terminated, truncated)`, Box spaces with bounds), and
//! [`TimeLimit`] adds the truncation Gymnasium's registry wraps each env in. Native ports live
//! in their own modules; [`make_env`] is the registry that maps an env id to one of them, and
//! every other id (or `gym:ID`) to the Gymnasium bridge ([`bridge`]).

pub mod bridge;
pub mod metadata;
pub mod mountain_car;
pub mod pendulum;
pub mod render;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

pub use render::RgbImage;

/// Errors of the environment layer: unknown ids, malformed actions or states.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error("unknown environment id `{0}` (native envs: {known}; other ids go to Gymnasium 1.4.0 through the bridge, which does not know it either)", known = NATIVE_ENV_IDS.join(", "))]
    UnknownEnv(String),
    /// The Gymnasium bridge failed: worker missing, crashed, hung or raised (with its traceback).
    #[error("Gymnasium bridge ({env}): {message}")]
    Bridge { env: String, message: String },
    /// The env exists but the bridge cannot do what was asked (non-Box spaces, set_state).
    #[error("{env}: {reason}")]
    Unsupported { env: String, reason: String },
    #[error("{env}: action has {got} dimensions, expected {expected}")]
    ActionDim { env: String, got: usize, expected: usize },
    #[error("{env}: {what} must be finite, got {value}")]
    NotFinite { env: String, what: String, value: f64 },
    #[error("{env}: physical state has {got} values, expected {expected} ({names})")]
    StateDim { env: String, got: usize, expected: usize, names: String },
    #[error("{env}: observation has {got} values, expected {expected}")]
    ObsDim { env: String, got: usize, expected: usize },
}

/// The ids [`make_env`] builds natively.
pub const NATIVE_ENV_IDS: &[&str] = &["Pendulum-v1", "MountainCarContinuous-v0"];

/// A Gymnasium `Box` space: elementwise bounds, float32 as in Gymnasium.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BoxSpace {
    pub low: Vec<f32>,
    pub high: Vec<f32>,
}

impl BoxSpace {
    pub fn new(low: Vec<f32>, high: Vec<f32>) -> Self {
        assert_eq!(low.len(), high.len(), "Box bounds of different lengths");
        Self { low, high }
    }
    pub fn dim(&self) -> usize {
        self.low.len()
    }
    /// Maps an action in [-1, 1] to the bounds, as SB3's `unscale_action`.
    pub fn unscale(&self, a: &[f32]) -> Vec<f32> {
        a.iter()
            .zip(self.low.iter().zip(&self.high))
            .map(|(&x, (&lo, &hi))| lo + 0.5 * (x + 1.0) * (hi - lo))
            .collect()
    }
    /// Maps an action in env units to [-1, 1], as SB3's `scale_action`.
    pub fn scale(&self, a: &[f32]) -> Vec<f32> {
        a.iter()
            .zip(self.low.iter().zip(&self.high))
            .map(|(&x, (&lo, &hi))| 2.0 * (x - lo) / (hi - lo) - 1.0)
            .collect()
    }
}

/// What one `step` returns, as Gymnasium's 5-tuple without `info`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Step {
    pub obs: Vec<f32>,
    pub reward: f64,
    pub terminated: bool,
    pub truncated: bool,
}

/// An environment with Gymnasium semantics.
pub trait Env: Send {
    /// The Gymnasium id, e.g. `Pendulum-v1`.
    fn id(&self) -> &str;
    fn observation_space(&self) -> &BoxSpace;
    fn action_space(&self) -> &BoxSpace;
    /// The observation's shape before flattening (CarRacing: `[96, 96, 3]`, H × W × C);
    /// observations always travel flattened row-major.
    fn observation_shape(&self) -> Vec<usize> {
        vec![self.observation_space().dim()]
    }
    /// Reseeds the env's generator when `seed` is given (Gymnasium: `reset(seed=...)`), then
    /// samples an initial state from the documented distribution. Native envs never fail; a
    /// bridged env whose worker has failed returns [`EnvError::Bridge`] with its traceback.
    fn reset(&mut self, seed: Option<u64>) -> Result<Vec<f32>, EnvError>;
    /// Advances one step with an action in env units. Never panics: a wrong-length action is
    /// tolerated (a missing component counts as 0, extra ones are ignored) and reported by
    /// [`Env::check_action`], which callers taking user input run first. Fails as `reset` does.
    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError>;
    /// Names of the physical state variables that [`Env::set_state`] takes.
    fn state_names(&self) -> &'static [&'static str];
    /// Sets the physical state (Pendulum: theta, thetadot; MountainCar: position, velocity)
    /// and returns the matching observation.
    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError>;
    /// The physical state that produced an observation (the inverse of the observation map).
    fn state_from_obs(&self, obs: &[f32]) -> Result<Vec<f64>, EnvError>;
    /// Renders the physical state like Gymnasium's `rgb_array` frame.
    fn render_state(&self, state: &[f64]) -> Result<RgbImage, EnvError>;
    /// Episode length at which [`TimeLimit`] truncates (the registry's `max_episode_steps`).
    fn max_episode_steps(&self) -> usize;

    /// Everything the env's future depends on (physical state, its generator, the time
    /// limit's step count) as opaque bytes that [`Env::restore`] takes back, so that a run
    /// stopped mid-episode continues exactly (`protosac train --resume`). Envs that cannot
    /// say so return [`EnvError::Unsupported`].
    fn snapshot(&self) -> Result<Vec<u8>, EnvError> {
        Err(EnvError::Unsupported { env: self.id().into(), reason: "no snapshot of its state".into() })
    }
    /// Puts the env back into the state [`Env::snapshot`] saw.
    fn restore(&mut self, _snapshot: &[u8]) -> Result<(), EnvError> {
        Err(EnvError::Unsupported { env: self.id().into(), reason: "no snapshot of its state".into() })
    }

    /// Renders the state behind an observation (prototype galleries show these).
    fn render_obs(&self, obs: &[f32]) -> Result<RgbImage, EnvError> {
        let state = self.state_from_obs(obs)?;
        self.render_state(&state)
    }

    /// Checks an action's length and finiteness before it reaches `step`.
    fn check_action(&self, action: &[f32]) -> Result<(), EnvError> {
        let expected = self.action_space().dim();
        if action.len() != expected {
            return Err(EnvError::ActionDim { env: self.id().into(), got: action.len(), expected });
        }
        if let Some(&v) = action.iter().find(|v| !v.is_finite()) {
            return Err(EnvError::NotFinite {
                env: self.id().into(),
                what: "action".into(),
                value: v as f64,
            });
        }
        Ok(())
    }
}

/// Gymnasium's `TimeLimit` wrapper: `truncated` becomes true at `max_episode_steps`.
pub struct TimeLimit<E: Env> {
    inner: E,
    elapsed: usize,
}

impl<E: Env> TimeLimit<E> {
    pub fn new(inner: E) -> Self {
        Self { inner, elapsed: 0 }
    }
    pub fn elapsed(&self) -> usize {
        self.elapsed
    }
}

impl<E: Env> Env for TimeLimit<E> {
    fn id(&self) -> &str {
        self.inner.id()
    }
    fn observation_space(&self) -> &BoxSpace {
        self.inner.observation_space()
    }
    fn observation_shape(&self) -> Vec<usize> {
        self.inner.observation_shape()
    }
    fn action_space(&self) -> &BoxSpace {
        self.inner.action_space()
    }
    fn reset(&mut self, seed: Option<u64>) -> Result<Vec<f32>, EnvError> {
        self.elapsed = 0;
        self.inner.reset(seed)
    }
    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        let mut step = self.inner.step(action)?;
        self.elapsed += 1;
        if self.elapsed >= self.inner.max_episode_steps() {
            step.truncated = true;
        }
        Ok(step)
    }
    fn state_names(&self) -> &'static [&'static str] {
        self.inner.state_names()
    }
    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        self.elapsed = 0;
        self.inner.set_state(state)
    }
    fn state_from_obs(&self, obs: &[f32]) -> Result<Vec<f64>, EnvError> {
        self.inner.state_from_obs(obs)
    }
    fn render_state(&self, state: &[f64]) -> Result<RgbImage, EnvError> {
        self.inner.render_state(state)
    }
    fn max_episode_steps(&self) -> usize {
        self.inner.max_episode_steps()
    }
    /// The inner env's snapshot after the episode's step count.
    fn snapshot(&self) -> Result<Vec<u8>, EnvError> {
        let mut w = SnapshotWriter::default();
        w.u64(self.elapsed as u64);
        w.0.extend(self.inner.snapshot()?);
        Ok(w.0)
    }
    fn restore(&mut self, snapshot: &[u8]) -> Result<(), EnvError> {
        let id = self.id().to_string();
        let mut r = SnapshotReader::new(&id, snapshot);
        let elapsed = r.u64()? as usize;
        self.inner.restore(r.rest())?;
        self.elapsed = elapsed;
        Ok(())
    }
}

/// The env registry: builds a native env by Gymnasium id, wrapped in [`TimeLimit`]; any other
/// id runs in Gymnasium through the bridge ([`bridge::GymEnv`], Gymnasium's own TimeLimit), and
/// `gym:ID` forces the bridge for a native id too (`gym:Pendulum-v1`).
pub fn make_env(id: &str) -> Result<Box<dyn Env>, EnvError> {
    if let Some(gym_id) = id.strip_prefix(bridge::FORCE_PREFIX) {
        return Ok(Box::new(bridge::GymEnv::make(gym_id, id)?));
    }
    match id {
        "Pendulum-v1" => Ok(Box::new(TimeLimit::new(pendulum::Pendulum::new()))),
        "MountainCarContinuous-v0" => {
            Ok(Box::new(TimeLimit::new(mountain_car::MountainCarContinuous::new())))
        }
        other => Ok(Box::new(bridge::GymEnv::make(other, other)?)),
    }
}

/// The generator each env owns; `reset(Some(seed))` replaces it as Gymnasium's `np_random`.
pub(crate) fn seeded_rng(seed: Option<u64>) -> ChaCha8Rng {
    match seed {
        Some(s) => ChaCha8Rng::seed_from_u64(s),
        None => ChaCha8Rng::from_entropy(),
    }
}

/// Writes a native env's snapshot: little-endian numbers and generator states, in order.
#[derive(Default)]
pub(crate) struct SnapshotWriter(pub Vec<u8>);

impl SnapshotWriter {
    pub fn u64(&mut self, v: u64) {
        self.0.extend(v.to_le_bytes());
    }
    /// Bit for bit (`to_bits`), so the state comes back exactly.
    pub fn f64(&mut self, v: f64) {
        self.u64(v.to_bits());
    }
    /// A ChaCha generator's seed, stream and position in its stream: 56 bytes.
    pub fn rng(&mut self, rng: &ChaCha8Rng) {
        self.0.extend(rng.get_seed());
        self.u64(rng.get_stream());
        self.0.extend(rng.get_word_pos().to_le_bytes());
    }
}

/// Reads what [`SnapshotWriter`] wrote; a short or foreign snapshot is an error, not a panic.
pub(crate) struct SnapshotReader<'a> {
    env: &'a str,
    bytes: &'a [u8],
}

impl<'a> SnapshotReader<'a> {
    pub fn new(env: &'a str, bytes: &'a [u8]) -> Self {
        Self { env, bytes }
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8], EnvError> {
        if self.bytes.len() < n {
            return Err(EnvError::Unsupported {
                env: self.env.into(),
                reason: "the saved env snapshot is truncated or from another env".into(),
            });
        }
        let (head, tail) = self.bytes.split_at(n);
        self.bytes = tail;
        Ok(head)
    }
    pub fn u64(&mut self) -> Result<u64, EnvError> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into().expect("8 bytes")))
    }
    pub fn f64(&mut self) -> Result<f64, EnvError> {
        Ok(f64::from_bits(self.u64()?))
    }
    pub fn rng(&mut self) -> Result<ChaCha8Rng, EnvError> {
        let seed: [u8; 32] = self.take(32)?.try_into().expect("32 bytes");
        let stream = self.u64()?;
        let pos = u128::from_le_bytes(self.take(16)?.try_into().expect("16 bytes"));
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(stream);
        rng.set_word_pos(pos);
        Ok(rng)
    }
    /// What is left (a wrapped env's own snapshot).
    pub fn rest(self) -> &'a [u8] {
        self.bytes
    }
    /// Checks that nothing is left over.
    pub fn end(self) -> Result<(), EnvError> {
        if self.bytes.is_empty() {
            Ok(())
        } else {
            Err(EnvError::Unsupported {
                env: self.env.into(),
                reason: "the saved env snapshot is longer than this env's (another env?)".into(),
            })
        }
    }
}

pub(crate) fn check_state_len(
    env: &str,
    state: &[f64],
    names: &'static [&'static str],
) -> Result<(), EnvError> {
    if state.len() != names.len() {
        return Err(EnvError::StateDim {
            env: env.into(),
            got: state.len(),
            expected: names.len(),
            names: names.join(", "),
        });
    }
    if let Some(&v) = state.iter().find(|v| !v.is_finite()) {
        return Err(EnvError::NotFinite { env: env.into(), what: "state".into(), value: v });
    }
    Ok(())
}

#[cfg(test)]
mod snapshot_tests {
    use super::*;

    /// A snapshot taken mid-episode, restored into a fresh instance, gives the same steps,
    /// truncation and next resets as the original (state, generator and time limit).
    #[test]
    fn native_envs_continue_exactly_from_a_snapshot() {
        for id in NATIVE_ENV_IDS {
            let mut env = make_env(id).unwrap();
            env.reset(Some(7)).unwrap();
            let a = vec![0.3f32; env.action_space().dim()];
            for _ in 0..150 {
                env.step(&a).unwrap();
            }
            let snap = env.snapshot().unwrap();
            let mut copy = make_env(id).unwrap();
            copy.restore(&snap).unwrap();
            let run = |e: &mut Box<dyn Env>| -> Vec<Step> {
                let mut out: Vec<Step> = (0..1000).map(|_| e.step(&a).unwrap()).collect();
                out.push(Step {
                    obs: e.reset(None).unwrap(),
                    reward: 0.0,
                    terminated: false,
                    truncated: false,
                });
                out
            };
            let (x, y) = (run(&mut env), run(&mut copy));
            assert!(x == y, "{id}: the restored env diverged");
            assert!(x.iter().any(|s| s.truncated), "{id}: the time limit is part of the snapshot");
            // Another env's snapshot is refused, not misread.
            let other = make_env(NATIVE_ENV_IDS.iter().find(|o| *o != id).unwrap()).unwrap();
            assert!(copy.restore(&other.snapshot().unwrap()[..20]).is_err());
        }
    }
}
