//! Native port of Gymnasium 1.4.0's `MountainCarContinuous-v0`
//! (`gymnasium/envs/classic_control/continuous_mountain_car.py`), with its renderer.
//! [`MountainCarContinuous`] replays Gymnasium's arithmetic in the precision numpy 2 gives it:
//! float64 right after a reset or [`Env::set_state`], float32 after a step. Details (the
//! per-op precision, seeding, the start state): docs/envs.md, "MountainCarContinuous-v0".

use std::ops::{Add, Mul};

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::render::{gfx, rotate_rad, RgbImage, BLACK, WHITE};
use crate::{check_state_len, seeded_rng, BoxSpace, Env, EnvError, SnapshotReader, SnapshotWriter, Step};

pub const ID: &str = "MountainCarContinuous-v0";
pub const MIN_ACTION: f32 = -1.0;
pub const MAX_ACTION: f32 = 1.0;
pub const MIN_POSITION: f64 = -1.2;
pub const MAX_POSITION: f64 = 0.6;
pub const MAX_SPEED: f64 = 0.07;
pub const GOAL_POSITION: f64 = 0.45;
pub const GOAL_VELOCITY: f64 = 0.0;
pub const POWER: f64 = 0.0015;
/// Registry `max_episode_steps`.
pub const MAX_EPISODE_STEPS: usize = 999;
const STATE_NAMES: &[&str] = &["position", "velocity"];

/// The state with the dtype Gymnasium's array would have.
#[derive(Clone, Copy, Debug, PartialEq)]
enum State {
    /// float64, as created by `reset` (and by `set_state`).
    Wide { position: f64, velocity: f64 },
    /// float32, as stored by `step`.
    Narrow { position: f32, velocity: f32 },
}

impl State {
    fn values(self) -> [f64; 2] {
        match self {
            State::Wide { position, velocity } => [position, velocity],
            State::Narrow { position, velocity } => [position as f64, velocity as f64],
        }
    }
}

/// The clipped force: `min(max(action[0], -1.0), 1.0)` returns the float32 action itself when
/// in range and a Python float bound otherwise, which changes the precision downstream.
#[derive(Clone, Copy)]
enum Force {
    Float32(f32),
    PyFloat(f64),
}

/// The precision of one step's arithmetic: float32 or float64, with Python floats (weak
/// scalars under NEP 50) converted into it.
trait Precision: Copy + PartialOrd + Add<Output = Self> + Mul<Output = Self> {
    /// A Python float converted to this precision (round to nearest).
    fn weak(x: f64) -> Self;
    fn to_f64(self) -> f64;
    fn to_f32(self) -> f32;
}

impl Precision for f32 {
    fn weak(x: f64) -> Self {
        x as f32
    }
    fn to_f64(self) -> f64 {
        self as f64
    }
    fn to_f32(self) -> f32 {
        self
    }
}

impl Precision for f64 {
    fn weak(x: f64) -> Self {
        x
    }
    fn to_f64(self) -> f64 {
        self
    }
    fn to_f32(self) -> f32 {
        self as f32
    }
}

/// One step of `Continuous_MountainCarEnv.step` in precision `P`; returns the float32 state
/// that Gymnasium stores and whether the goal was reached.
fn physics<P: Precision>(position: P, velocity: P, force: Force) -> (f32, f32, bool) {
    // `math.cos(3 * position)`: the product is in P, the cosine a Python float.
    let gravity = 0.0025 * (P::weak(3.0) * position).to_f64().cos();
    let accel: f64 = match force {
        Force::Float32(a) => (a * POWER as f32 - gravity as f32) as f64,
        Force::PyFloat(a) => a * POWER - gravity,
    };
    // A float32 `accel` is exact in either precision; a Python float rounds into P.
    let mut velocity = velocity + P::weak(accel);
    if velocity > P::weak(MAX_SPEED) {
        velocity = P::weak(MAX_SPEED);
    }
    if velocity < P::weak(-MAX_SPEED) {
        velocity = P::weak(-MAX_SPEED);
    }
    let mut position = position + velocity;
    if position > P::weak(MAX_POSITION) {
        position = P::weak(MAX_POSITION);
    }
    if position < P::weak(MIN_POSITION) {
        position = P::weak(MIN_POSITION);
    }
    if position == P::weak(MIN_POSITION) && velocity < P::weak(0.0) {
        velocity = P::weak(0.0);
    }
    let terminated = position >= P::weak(GOAL_POSITION) && velocity >= P::weak(GOAL_VELOCITY);
    (position.to_f32(), velocity.to_f32(), terminated)
}

/// The continuous-action mountain car.
pub struct MountainCarContinuous {
    state: State,
    rng: ChaCha8Rng,
    observation_space: BoxSpace,
    action_space: BoxSpace,
}

impl Default for MountainCarContinuous {
    fn default() -> Self {
        Self::new()
    }
}

impl MountainCarContinuous {
    pub fn new() -> Self {
        Self {
            state: State::Wide { position: -0.5, velocity: 0.0 },
            rng: seeded_rng(None),
            observation_space: BoxSpace::new(
                vec![MIN_POSITION as f32, -MAX_SPEED as f32],
                vec![MAX_POSITION as f32, MAX_SPEED as f32],
            ),
            action_space: BoxSpace::new(vec![MIN_ACTION], vec![MAX_ACTION]),
        }
    }

    /// The physical state `[position, velocity]`.
    pub fn state(&self) -> [f64; 2] {
        self.state.values()
    }

    fn obs(&self) -> Vec<f32> {
        self.state.values().iter().map(|&v| v as f32).collect()
    }
}

impl Env for MountainCarContinuous {
    fn id(&self) -> &str {
        ID
    }
    fn observation_space(&self) -> &BoxSpace {
        &self.observation_space
    }
    fn action_space(&self) -> &BoxSpace {
        &self.action_space
    }

    /// Never fails (the `Result` is for bridged envs).
    fn reset(&mut self, seed: Option<u64>) -> Result<Vec<f32>, EnvError> {
        if seed.is_some() {
            self.rng = seeded_rng(seed);
        }
        let (low, high) = (-0.6, -0.4);
        let position = low + (high - low) * self.rng.gen::<f64>();
        self.state = State::Wide { position, velocity: 0.0 };
        Ok(self.obs())
    }

    /// A missing action component counts as 0 and extra components are ignored, so this
    /// never panics or fails; run [`Env::check_action`] on untrusted input.
    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        let a = action.first().copied().unwrap_or(0.0);
        let force = if a < MIN_ACTION {
            Force::PyFloat(MIN_ACTION as f64)
        } else if a > MAX_ACTION {
            Force::PyFloat(MAX_ACTION as f64)
        } else {
            Force::Float32(a)
        };
        let (position, velocity, terminated) = match self.state {
            State::Wide { position, velocity } => physics(position, velocity, force),
            State::Narrow { position, velocity } => physics(position, velocity, force),
        };
        self.state = State::Narrow { position, velocity };
        let mut reward = if terminated { 100.0 } else { 0.0 };
        reward -= (a as f64).powi(2) * 0.1;
        Ok(Step { obs: self.obs(), reward, terminated, truncated: false })
    }

    fn state_names(&self) -> &'static [&'static str] {
        STATE_NAMES
    }

    /// Sets `[position, velocity]` as a float64 state, like `reset` does (so the next step
    /// runs in float64, as Gymnasium's first step after a reset).
    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        check_state_len(ID, state, STATE_NAMES)?;
        self.state = State::Wide { position: state[0], velocity: state[1] };
        Ok(self.obs())
    }

    /// The observation is the state itself.
    fn state_from_obs(&self, obs: &[f32]) -> Result<Vec<f64>, EnvError> {
        if obs.len() != 2 {
            return Err(EnvError::ObsDim { env: ID.into(), got: obs.len(), expected: 2 });
        }
        if let Some(&v) = obs.iter().find(|v| !v.is_finite()) {
            return Err(EnvError::NotFinite { env: ID.into(), what: "observation".into(), value: v as f64 });
        }
        Ok(obs.iter().map(|&v| v as f64).collect())
    }

    fn render_state(&self, state: &[f64]) -> Result<RgbImage, EnvError> {
        check_state_len(ID, state, STATE_NAMES)?;
        Ok(render_frame(state[0]))
    }

    fn max_episode_steps(&self) -> usize {
        MAX_EPISODE_STEPS
    }
    /// The state with its precision (float64 after a reset, float32 after a step) and the
    /// generator (the time limit adds its step count).
    fn snapshot(&self) -> Result<Vec<u8>, EnvError> {
        let mut w = SnapshotWriter::default();
        w.u64(matches!(self.state, State::Narrow { .. }) as u64);
        let [position, velocity] = self.state.values();
        w.f64(position);
        w.f64(velocity);
        w.rng(&self.rng);
        Ok(w.0)
    }
    fn restore(&mut self, snapshot: &[u8]) -> Result<(), EnvError> {
        let mut r = SnapshotReader::new(ID, snapshot);
        let (narrow, position, velocity) = (r.u64()? == 1, r.f64()?, r.f64()?);
        let rng = r.rng()?;
        r.end()?;
        // A float32 state went out as f64 exactly, so it comes back as the same float32.
        self.state = if narrow {
            State::Narrow { position: position as f32, velocity: velocity as f32 }
        } else {
            State::Wide { position, velocity }
        };
        self.rng = rng;
        Ok(())
    }
}

const SCREEN_WIDTH: u32 = 600;
const SCREEN_HEIGHT: u32 = 400;
const WHEEL_COLOR: [u8; 3] = [128, 128, 128];
const FLAG_COLOR: [u8; 3] = [204, 204, 0];

/// The hill, `_height(xs)`.
fn height(x: f64) -> f64 {
    (3.0 * x).sin() * 0.45 + 0.55
}

/// Gymnasium's `Continuous_MountainCarEnv.render` in `rgb_array` mode (the velocity is not
/// drawn).
fn render_frame(pos: f64) -> RgbImage {
    let mut img = RgbImage::new(SCREEN_WIDTH, SCREEN_HEIGHT, WHITE);
    let world_width = MAX_POSITION - MIN_POSITION;
    let scale = SCREEN_WIDTH as f64 / world_width;
    let (carwidth, carheight) = (40.0, 20.0);

    // np.linspace(min, max, 100): start + i * step, with the last point exactly `max`.
    let n = 100;
    let step = (MAX_POSITION - MIN_POSITION) / (n - 1) as f64;
    let xys: Vec<(f64, f64)> = (0..n)
        .map(|i| {
            let x = if i == n - 1 { MAX_POSITION } else { MIN_POSITION + i as f64 * step };
            ((x - MIN_POSITION) * scale, height(x) * scale)
        })
        .collect();
    gfx::aalines(&mut img, &xys, BLACK);

    let clearance = 10.0;
    // Gymnasium rotates the car by cos(3·pos), not by the slope's angle; we keep that.
    let angle = (3.0 * pos).cos();
    let base = ((pos - MIN_POSITION) * scale, clearance + height(pos) * scale);
    let (l, r, t, b) = (-carwidth / 2.0, carwidth / 2.0, carheight, 0.0);
    let coords: Vec<(f64, f64)> = [(l, b), (l, t), (r, t), (r, b)]
        .into_iter()
        .map(|c| {
            let (x, y) = rotate_rad(c, angle);
            (x + base.0, y + base.1)
        })
        .collect();
    gfx::aa_filled_polygon(&mut img, &coords, BLACK);

    for c in [(carwidth / 4.0, 0.0), (-carwidth / 4.0, 0.0)] {
        let (x, y) = rotate_rad(c, angle);
        let wheel = ((x + base.0) as i64, (y + base.1) as i64);
        gfx::aa_filled_circle(&mut img, wheel.0, wheel.1, (carheight / 2.5) as i64, WHEEL_COLOR);
    }

    let flagx = ((GOAL_POSITION - MIN_POSITION) * scale) as i64;
    let flagy1 = (height(GOAL_POSITION) * scale) as i64;
    let flagy2 = flagy1 + 50;
    gfx::vline(&mut img, flagx, flagy1, flagy2, BLACK);
    let flag = [
        (flagx as f64, flagy2 as f64),
        (flagx as f64, (flagy2 - 10) as f64),
        ((flagx + 25) as f64, (flagy2 - 5) as f64),
    ];
    gfx::aa_filled_polygon(&mut img, &flag, FLAG_COLOR);

    img.flip_vertical();
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_step_after_set_state_is_float64_then_float32() {
        let mut env = MountainCarContinuous::new();
        env.set_state(&[-0.5, 0.0]).unwrap();
        assert!(matches!(env.state, State::Wide { .. }));
        env.step(&[0.3]).unwrap();
        assert!(matches!(env.state, State::Narrow { .. }));
    }

    #[test]
    fn unclipped_action_is_penalised() {
        let mut env = MountainCarContinuous::new();
        env.set_state(&[-0.5, 0.0]).unwrap();
        let s = env.step(&[3.0]).unwrap();
        assert!((s.reward + 0.9).abs() < 1e-12);
        // The force itself was clipped to 1: the velocity of a full-power push (up to the
        // float32 rounding of `accel` that the Python float path skips).
        let mut env2 = MountainCarContinuous::new();
        env2.set_state(&[-0.5, 0.0]).unwrap();
        let full = env2.step(&[1.0]).unwrap();
        assert!((full.obs[1] - s.obs[1]).abs() < 1e-8);
        assert!((full.reward + 0.1).abs() < 1e-12);
    }
}
