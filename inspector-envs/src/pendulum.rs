//! Native port of Gymnasium 1.4.0's `Pendulum-v1` (`gymnasium/envs/classic_control/pendulum.py`),
//! with its renderer: dynamics, clipping, cost and observation map op by op, including numpy
//! 2's float32 products of the torque. Seeding gives Gymnasium's start distribution but not its
//! samples; [`Env::set_state`] starts from a Gymnasium state exactly. Details: docs/envs.md,
//! "Pendulum-v1".

use std::f64::consts::PI;

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::render::{gfx, rotate_rad, Coverage, RgbImage, BLACK, WHITE};
use crate::{check_state_len, seeded_rng, BoxSpace, Env, EnvError, SnapshotReader, SnapshotWriter, Step};

pub const ID: &str = "Pendulum-v1";
pub const MAX_SPEED: f64 = 8.0;
pub const MAX_TORQUE: f32 = 2.0;
pub const DT: f64 = 0.05;
pub const G: f64 = 10.0;
pub const M: f64 = 1.0;
pub const L: f64 = 1.0;
/// Registry `max_episode_steps`.
pub const MAX_EPISODE_STEPS: usize = 200;
const STATE_NAMES: &[&str] = &["theta", "thetadot"];

/// Gymnasium's `angle_normalize`: maps an angle to [-π, π) with numpy's floored modulo
/// (`rem_euclid` equals numpy's `%` for a positive divisor).
pub fn angle_normalize(x: f64) -> f64 {
    (x + PI).rem_euclid(2.0 * PI) - PI
}

/// The pendulum swing-up task.
pub struct Pendulum {
    theta: f64,
    thetadot: f64,
    /// The last clipped torque, for the torque arrow; `None` after a reset or `set_state`.
    last_u: Option<f32>,
    rng: ChaCha8Rng,
    observation_space: BoxSpace,
    action_space: BoxSpace,
}

impl Default for Pendulum {
    fn default() -> Self {
        Self::new()
    }
}

impl Pendulum {
    pub fn new() -> Self {
        let high = vec![1.0, 1.0, MAX_SPEED as f32];
        Self {
            theta: PI,
            thetadot: 0.0,
            last_u: None,
            rng: seeded_rng(None),
            observation_space: BoxSpace::new(high.iter().map(|h| -h).collect(), high),
            action_space: BoxSpace::new(vec![-MAX_TORQUE], vec![MAX_TORQUE]),
        }
    }

    /// The physical state `[theta, thetadot]`.
    pub fn state(&self) -> [f64; 2] {
        [self.theta, self.thetadot]
    }

    /// The clipped torque of the last step, `None` since the last reset or `set_state`.
    pub fn last_u(&self) -> Option<f32> {
        self.last_u
    }

    fn obs(&self) -> Vec<f32> {
        vec![self.theta.cos() as f32, self.theta.sin() as f32, self.thetadot as f32]
    }

    /// Renders the current state with the torque arrow of the last step, like Gymnasium's
    /// `render()` after a step.
    pub fn render(&self) -> RgbImage {
        render_frame(self.theta, self.last_u)
    }

    /// Renders a physical state with the torque arrow for torque `u` (`None`: no arrow).
    pub fn render_state_with_torque(&self, state: &[f64], u: Option<f32>) -> Result<RgbImage, EnvError> {
        check_state_len(ID, state, STATE_NAMES)?;
        if let Some(u) = u.filter(|u| !u.is_finite()) {
            return Err(EnvError::NotFinite { env: ID.into(), what: "torque".into(), value: u as f64 });
        }
        Ok(render_frame(state[0], u))
    }
}

impl Env for Pendulum {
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
        // numpy's uniform(low, high) is low + (high - low) * U[0, 1), drawn in order.
        let (hi_th, hi_thdot) = (PI, 1.0);
        self.theta = -hi_th + (2.0 * hi_th) * self.rng.gen::<f64>();
        self.thetadot = -hi_thdot + (2.0 * hi_thdot) * self.rng.gen::<f64>();
        self.last_u = None;
        Ok(self.obs())
    }

    /// A missing action component counts as 0 torque and extra components are ignored, so
    /// this never panics or fails; run [`Env::check_action`] on untrusted input.
    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        let (th, thdot) = (self.theta, self.thetadot);
        // np.clip on the float32 action keeps it float32.
        let u: f32 = action.first().copied().unwrap_or(0.0).clamp(-MAX_TORQUE, MAX_TORQUE);
        self.last_u = Some(u);
        // `0.001 * (u**2)`: a Python float times a float32 scalar is float32 under NEP 50.
        let torque_cost = (0.001f32 * (u * u)) as f64;
        // Parenthesised as Python evaluates `0.1 * thdot**2`, so the rounding matches.
        let costs = angle_normalize(th).powi(2) + 0.1 * (thdot * thdot) + torque_cost;

        // `3.0 / (m * l**2) * u` is float32 as well; the sum with the float64 gravity term is
        // float64.
        let torque_term = ((3.0 / (M * L * L)) as f32 * u) as f64;
        let newthdot = thdot + (3.0 * G / (2.0 * L) * th.sin() + torque_term) * DT;
        let newthdot = newthdot.clamp(-MAX_SPEED, MAX_SPEED);
        let newth = th + newthdot * DT;
        self.theta = newth;
        self.thetadot = newthdot;

        Ok(Step { obs: self.obs(), reward: -costs, terminated: false, truncated: false })
    }

    fn state_names(&self) -> &'static [&'static str] {
        STATE_NAMES
    }

    /// Sets `[theta, thetadot]` (the last torque is forgotten, as after a reset).
    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        check_state_len(ID, state, STATE_NAMES)?;
        self.theta = state[0];
        self.thetadot = state[1];
        self.last_u = None;
        Ok(self.obs())
    }

    /// θ = atan2(sin θ, cos θ) (in [-π, π]; the winding number is not observable).
    fn state_from_obs(&self, obs: &[f32]) -> Result<Vec<f64>, EnvError> {
        if obs.len() != 3 {
            return Err(EnvError::ObsDim { env: ID.into(), got: obs.len(), expected: 3 });
        }
        if let Some(&v) = obs.iter().find(|v| !v.is_finite()) {
            return Err(EnvError::NotFinite { env: ID.into(), what: "observation".into(), value: v as f64 });
        }
        Ok(vec![(obs[1] as f64).atan2(obs[0] as f64), obs[2] as f64])
    }

    /// The frame without a torque arrow (an arbitrary state has no action); see
    /// [`Pendulum::render_state_with_torque`].
    fn render_state(&self, state: &[f64]) -> Result<RgbImage, EnvError> {
        self.render_state_with_torque(state, None)
    }

    fn max_episode_steps(&self) -> usize {
        MAX_EPISODE_STEPS
    }
    /// θ, θ̇, the last torque and the generator (the time limit adds its step count).
    fn snapshot(&self) -> Result<Vec<u8>, EnvError> {
        let mut w = SnapshotWriter::default();
        w.f64(self.theta);
        w.f64(self.thetadot);
        w.u64(self.last_u.is_some() as u64);
        w.f64(self.last_u.unwrap_or(0.0) as f64);
        w.rng(&self.rng);
        Ok(w.0)
    }
    fn restore(&mut self, snapshot: &[u8]) -> Result<(), EnvError> {
        let mut r = SnapshotReader::new(ID, snapshot);
        let (theta, thetadot, has_u, u) = (r.f64()?, r.f64()?, r.u64()? == 1, r.f64()? as f32);
        let rng = r.rng()?;
        r.end()?;
        (self.theta, self.thetadot, self.last_u, self.rng) = (theta, thetadot, has_u.then_some(u), rng);
        Ok(())
    }
}

const SCREEN_DIM: u32 = 500;
const ROD_COLOR: [u8; 3] = [204, 77, 77];

/// Gymnasium's `PendulumEnv.render` in `rgb_array` mode.
fn render_frame(theta: f64, last_u: Option<f32>) -> RgbImage {
    let mut img = RgbImage::new(SCREEN_DIM, SCREEN_DIM, WHITE);
    let bound = 2.2;
    let scale = SCREEN_DIM as f64 / (bound * 2.0);
    let offset = (SCREEN_DIM / 2) as f64;

    let rod_length = 1.0 * scale;
    let rod_width = 0.2 * scale;
    let (l, r, t, b) = (0.0, rod_length, rod_width / 2.0, -rod_width / 2.0);
    let angle = theta + PI / 2.0;
    let coords: Vec<(f64, f64)> = [(l, b), (l, t), (r, t), (r, b)]
        .into_iter()
        .map(|c| {
            let (x, y) = rotate_rad(c, angle);
            (x + offset, y + offset)
        })
        .collect();
    gfx::aa_filled_polygon(&mut img, &coords, ROD_COLOR);
    let cap = (rod_width / 2.0) as i64;
    gfx::aa_filled_circle(&mut img, offset as i64, offset as i64, cap, ROD_COLOR);
    let (ex, ey) = rotate_rad((rod_length, 0.0), angle);
    // Python's int() truncates toward zero, as `as i64` does.
    gfx::aa_filled_circle(&mut img, (ex + offset) as i64, (ey + offset) as i64, cap, ROD_COLOR);

    if let Some(u) = last_u {
        draw_torque_arrow(&mut img, scale, offset, u);
    }

    gfx::aa_filled_circle(&mut img, offset as i64, offset as i64, (0.05 * scale) as i64, BLACK);
    img.flip_vertical();
    img
}

/// Gymnasium blits `assets/clockwise.png` (329×312, a black three-quarter circle ending in an
/// arrowhead) smooth-scaled to a square of side `scale·|u|/2`, centred on the axle and
/// mirrored horizontally for positive (counter-clockwise) torque. We draw the same icon from
/// its measured geometry instead of shipping the asset.
fn draw_torque_arrow(img: &mut RgbImage, scale: f64, offset: f64, u: f32) {
    const ICON_W: f64 = 329.0;
    const ICON_H: f64 = 312.0;
    // Arc: centre, mid radius and half thickness in icon pixels; it runs clockwise on screen
    // from 12 o'clock round to about 9 o'clock, where the arrowhead sits.
    const CX: f64 = 172.5;
    const CY: f64 = 155.5;
    const R: f64 = 151.0;
    const HALF: f64 = 5.0;
    let arc_end = 178.0f64.to_radians();
    // The arrowhead is a dart: tip, two wings and a notch where the arc joins it.
    let (tip, notch) = ((21.5, 109.0), (22.0, 157.0));
    let wings = [(44.5, 170.0), (-0.5, 170.0)];

    let side = (scale * (u.abs() as f64) / 2.0).trunc();
    if side < 1.0 {
        return;
    }
    // Top-left pixel of the blit: offset - rect.centerx, with centerx = side // 2.
    let x0 = offset - (side / 2.0).floor();
    let y0 = x0;
    let mirror = u > 0.0;
    let mut mask = Coverage::new(img.width, img.height);
    let bounds = (x0 - 0.5, y0 - 0.5, x0 + side - 0.5, y0 + side - 0.5);
    mask.add_where(bounds, |x, y| {
        // Surface pixel → icon coordinates; the blit is flipped vertically (the final frame
        // flip undoes that) and horizontally when mirrored.
        let mut ix = (x - (x0 - 0.5)) / side * ICON_W;
        if mirror {
            ix = ICON_W - ix;
        }
        let iy = ICON_H - (y - (y0 - 0.5)) / side * ICON_H;
        let (dx, dy) = (ix - CX, iy - CY);
        let dist = (dx * dx + dy * dy).sqrt();
        // Angle measured clockwise on the icon (y down) from 12 o'clock.
        let from_top = (dx.atan2(-dy) + 2.0 * PI) % (2.0 * PI);
        let on_arc = (dist - R).abs() <= HALF && from_top <= arc_end + PI / 2.0;
        on_arc || wings.iter().any(|&w| in_triangle((ix, iy), [tip, w, notch]))
    });
    img.paint(&mask, BLACK);
}

fn in_triangle(p: (f64, f64), t: [(f64, f64); 3]) -> bool {
    let side = |a: (f64, f64), b: (f64, f64)| (b.0 - a.0) * (p.1 - a.1) - (b.1 - a.1) * (p.0 - a.0);
    let (d0, d1, d2) = (side(t[0], t[1]), side(t[1], t[2]), side(t[2], t[0]));
    (d0 >= 0.0 && d1 >= 0.0 && d2 >= 0.0) || (d0 <= 0.0 && d1 <= 0.0 && d2 <= 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angle_normalize_matches_numpy_floored_modulo() {
        assert_eq!(angle_normalize(0.0), 0.0);
        assert!((angle_normalize(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
        assert!((angle_normalize(-3.0 * PI / 2.0) - PI / 2.0).abs() < 1e-12);
        assert!((angle_normalize(12.5) - (12.5 - 4.0 * PI)).abs() < 1e-12);
        assert_eq!(angle_normalize(PI), -PI);
    }

    #[test]
    fn torque_arrow_is_drawn_and_mirrored() {
        let env = Pendulum::new();
        let plain = env.render_state(&[PI, 0.0]).unwrap();
        let cw = env.render_state_with_torque(&[PI, 0.0], Some(-2.0)).unwrap();
        let ccw = env.render_state_with_torque(&[PI, 0.0], Some(2.0)).unwrap();
        let dark = |img: &RgbImage| img.data.chunks(3).filter(|p| p[0] < 64).count();
        assert!(dark(&cw) > dark(&plain) + 500);
        assert_ne!(cw, ccw);
        assert!(env.render_state_with_torque(&[0.0, 0.0], Some(f32::NAN)).is_err());
    }
}
