//! Behaviour of the native envs that the Gymnasium replay does not cover: reset distributions
//! and determinism, spaces, input validation, the observation/state maps and the registry.

use std::f64::consts::PI;

use inspector_envs::{make_env, BoxSpace, Env, EnvError, NATIVE_ENV_IDS};

const PENDULUM: &str = "Pendulum-v1";
const MOUNTAIN_CAR: &str = "MountainCarContinuous-v0";

#[test]
fn reset_samples_fall_in_the_documented_ranges() {
    let mut pendulum = make_env(PENDULUM).unwrap();
    let mut car = make_env(MOUNTAIN_CAR).unwrap();
    let (mut th_lo, mut th_hi, mut v_lo, mut v_hi) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    let (mut pos_lo, mut pos_hi) = (f64::MAX, f64::MIN);
    for seed in 0..2000 {
        let obs = pendulum.reset(Some(seed)).unwrap();
        let state = pendulum.state_from_obs(&obs).unwrap();
        assert!((-PI..=PI).contains(&state[0]), "seed {seed}: theta {}", state[0]);
        assert!((-1.0..=1.0).contains(&state[1]), "seed {seed}: thetadot {}", state[1]);
        th_lo = th_lo.min(state[0]);
        th_hi = th_hi.max(state[0]);
        v_lo = v_lo.min(state[1]);
        v_hi = v_hi.max(state[1]);

        let obs = car.reset(Some(seed)).unwrap();
        // float32 rounding of the float64 sample may land on the bound itself.
        assert!((-0.6..=-0.4).contains(&(obs[0] as f64)) || obs[0] == -0.6f32, "seed {seed}: {obs:?}");
        assert_eq!(obs[1], 0.0);
        pos_lo = pos_lo.min(obs[0] as f64);
        pos_hi = pos_hi.max(obs[0] as f64);
    }
    // The samples spread over the whole range, not a corner of it.
    assert!(th_lo < -3.0 && th_hi > 3.0, "theta range {th_lo}..{th_hi}");
    assert!(v_lo < -0.95 && v_hi > 0.95, "thetadot range {v_lo}..{v_hi}");
    assert!(pos_lo < -0.59 && pos_hi > -0.41, "position range {pos_lo}..{pos_hi}");
}

#[test]
fn reset_with_a_seed_is_deterministic_and_none_continues() {
    for id in NATIVE_ENV_IDS {
        let mut a = make_env(id).unwrap();
        let mut b = make_env(id).unwrap();
        let first = a.reset(Some(42)).unwrap();
        assert_eq!(first, b.reset(Some(42)).unwrap(), "{id}");
        // Unseeded resets continue the seeded stream, identically in both envs.
        let next_a: Vec<_> = (0..5).map(|_| a.reset(None).unwrap()).collect();
        let next_b: Vec<_> = (0..5).map(|_| b.reset(None).unwrap()).collect();
        assert_eq!(next_a, next_b, "{id}");
        assert!(next_a.iter().any(|o| *o != first), "{id}: reset(None) repeated the start");
        assert_ne!(a.reset(Some(1)).unwrap(), a.reset(Some(2)).unwrap(), "{id}");
        // Same seed, same trajectory.
        let (mut x, mut y) = (make_env(id).unwrap(), make_env(id).unwrap());
        x.reset(Some(9)).unwrap();
        y.reset(Some(9)).unwrap();
        for t in 0..50 {
            let action = [((t as f32) * 0.37).sin()];
            assert_eq!(x.step(&action).unwrap(), y.step(&action).unwrap(), "{id} step {t}");
        }
    }
}

#[test]
fn spaces_match_gymnasium_bounds() {
    let pendulum = make_env(PENDULUM).unwrap();
    assert_eq!(pendulum.observation_space(), &BoxSpace::new(vec![-1.0, -1.0, -8.0], vec![1.0, 1.0, 8.0]));
    assert_eq!(pendulum.action_space(), &BoxSpace::new(vec![-2.0], vec![2.0]));
    assert_eq!(pendulum.max_episode_steps(), 200);
    assert_eq!(pendulum.state_names(), &["theta", "thetadot"]);

    let car = make_env(MOUNTAIN_CAR).unwrap();
    // Gymnasium builds these from float64 constants cast to float32.
    assert_eq!(
        car.observation_space(),
        &BoxSpace::new(vec![-1.2f64 as f32, -0.07f64 as f32], vec![0.6f64 as f32, 0.07f64 as f32])
    );
    assert_eq!(car.action_space(), &BoxSpace::new(vec![-1.0], vec![1.0]));
    assert_eq!(car.max_episode_steps(), 999);
    assert_eq!(car.state_names(), &["position", "velocity"]);
}

#[test]
fn box_space_scale_and_unscale_round_trip() {
    let space = BoxSpace::new(vec![-2.0, -1.2, 0.0], vec![2.0, 0.6, 10.0]);
    assert_eq!(space.unscale(&[-1.0, -1.0, -1.0]), vec![-2.0, -1.2, 0.0]);
    assert_eq!(space.unscale(&[1.0, 1.0, 1.0]), vec![2.0, 0.6, 10.0]);
    for i in 0..=20 {
        let u = -1.0 + 0.1 * i as f32;
        let a = [u, u, u];
        let env_units = space.unscale(&a);
        for (x, y) in space.scale(&env_units).iter().zip(&a) {
            assert!((x - y).abs() < 1e-6, "{a:?} -> {env_units:?}");
        }
        for (x, y) in space.unscale(&space.scale(&env_units)).iter().zip(&env_units) {
            assert!((x - y).abs() < 1e-5);
        }
    }
}

#[test]
fn bad_states_and_observations_are_errors() {
    for id in NATIVE_ENV_IDS {
        let mut env = make_env(id).unwrap();
        assert!(matches!(env.set_state(&[0.1]), Err(EnvError::StateDim { got: 1, expected: 2, .. })));
        assert!(matches!(env.set_state(&[0.1, 0.2, 0.3]), Err(EnvError::StateDim { .. })));
        assert!(matches!(env.set_state(&[]), Err(EnvError::StateDim { .. })));
        assert!(matches!(env.set_state(&[f64::NAN, 0.0]), Err(EnvError::NotFinite { .. })));
        assert!(matches!(env.set_state(&[0.0, f64::INFINITY]), Err(EnvError::NotFinite { .. })));
        assert!(matches!(env.render_state(&[0.0]), Err(EnvError::StateDim { .. })));
        assert!(matches!(env.render_state(&[f64::NAN, 0.0]), Err(EnvError::NotFinite { .. })));
        assert!(matches!(env.state_from_obs(&[0.0; 7]), Err(EnvError::ObsDim { .. })));
        let dim = env.observation_space().dim();
        assert!(matches!(env.state_from_obs(&vec![f32::NAN; dim]), Err(EnvError::NotFinite { .. })));
        assert!(matches!(env.render_obs(&[]), Err(EnvError::ObsDim { .. })));
        assert!(matches!(env.check_action(&[0.0, 0.0]), Err(EnvError::ActionDim { .. })));
        assert!(matches!(env.check_action(&[f32::NAN]), Err(EnvError::NotFinite { .. })));
        assert!(env.check_action(&[0.5]).is_ok());
        // Errors render as messages naming the env.
        assert!(env.set_state(&[1.0]).unwrap_err().to_string().contains(id));
    }
    // Non-native ids go to the Gymnasium bridge: an id Gymnasium lacks is still unknown
    // (CartPole-v1 exists there but has Discrete actions: see bridge.rs).
    assert!(matches!(make_env("CartPole-v9"), Err(EnvError::UnknownEnv(_))));
}

#[test]
fn step_never_panics_on_odd_actions() {
    for id in NATIVE_ENV_IDS {
        // Each odd action moves the env exactly as the well-formed action it stands for moves
        // a twin from the same start: a missing component is 0, extra ones are ignored, and
        // out-of-bounds values (even infinite ones) clip to the bounds.
        let mut env = make_env(id).unwrap();
        let mut twin = make_env(id).unwrap();
        assert_eq!(env.reset(Some(0)).unwrap(), twin.reset(Some(0)).unwrap(), "{id}");
        let (low, high) = (env.action_space().low[0], env.action_space().high[0]);
        let cases: [(&[f32], f32); 4] =
            [(&[], 0.0), (&[0.1, 5.0, -3.0], 0.1), (&[f32::MAX], high), (&[f32::NEG_INFINITY], low)];
        for (odd, same) in cases {
            let (s, want) = (env.step(odd).unwrap(), twin.step(&[same]).unwrap());
            assert_eq!(s.obs, want.obs, "{id}: {odd:?} vs [{same}]");
            assert_eq!((s.terminated, s.truncated), (want.terminated, want.truncated), "{id}: {odd:?}");
            assert!(s.obs.iter().all(|o| o.is_finite()), "{id}: {odd:?} gave {:?}", s.obs);
            // The reward's action cost is Gymnasium's, on the unclipped action (MountainCar).
            if odd.len() != 1 || odd[0].is_finite() {
                assert!(s.reward.is_finite(), "{id}: {odd:?} reward {}", s.reward);
            }
        }
        // Extreme but finite states render without panicking, at the env's frame size.
        let size = |img: &inspector_envs::RgbImage| (img.width, img.height, img.data.len());
        let normal = size(&env.render_state(&[0.0, 0.0]).unwrap());
        assert_eq!(size(&env.render_state(&[1e300, -1e300]).unwrap()), normal, "{id}");
        assert_eq!(size(&env.render_state(&[-1e6, 0.0]).unwrap()), normal, "{id}");
    }
}

#[test]
fn state_from_obs_inverts_the_observation_map() {
    let mut pendulum = make_env(PENDULUM).unwrap();
    for &(theta, thetadot) in &[(0.0, 0.0), (3.0, -7.5), (-2.5, 1.0), (9.0, 0.25)] {
        let obs = pendulum.set_state(&[theta, thetadot]).unwrap();
        let state = pendulum.state_from_obs(&obs).unwrap();
        let wrapped = (theta + PI).rem_euclid(2.0 * PI) - PI;
        assert!((state[0] - wrapped).abs() < 1e-6, "{theta} -> {}", state[0]);
        assert!((state[1] - thetadot).abs() < 1e-6);
        // The recovered state reproduces the observation.
        let again = pendulum.set_state(&state).unwrap();
        for (a, b) in again.iter().zip(&obs) {
            assert!((a - b).abs() < 1e-6);
        }
    }
    let mut car = make_env(MOUNTAIN_CAR).unwrap();
    let obs = car.set_state(&[-0.9, 0.031]).unwrap();
    assert_eq!(obs, vec![-0.9f32, 0.031f32]);
    assert_eq!(car.state_from_obs(&obs).unwrap(), vec![-0.9f32 as f64, 0.031f32 as f64]);
}

#[test]
fn time_limit_truncates_and_set_state_restarts_the_count() {
    for id in NATIVE_ENV_IDS {
        let mut env = make_env(id).unwrap();
        env.reset(Some(3)).unwrap();
        let limit = env.max_episode_steps();
        // With zero force the car only rocks in the valley, never reaching the goal.
        let action = [0.0];
        for t in 1..=limit {
            let step = env.step(&action).unwrap();
            assert_eq!(step.truncated, t == limit, "{id} step {t}");
        }
        env.set_state(&[-0.5, 0.0]).unwrap();
        assert!(!env.step(&action).unwrap().truncated);
    }
}

#[test]
fn renders_have_gymnasium_frame_sizes() {
    let pendulum = make_env(PENDULUM).unwrap();
    let frame = pendulum.render_state(&[0.5, 0.0]).unwrap();
    assert_eq!((frame.width, frame.height, frame.data.len()), (500, 500, 500 * 500 * 3));
    let car = make_env(MOUNTAIN_CAR).unwrap();
    let frame = car.render_obs(&[-0.5, 0.0]).unwrap();
    assert_eq!((frame.width, frame.height, frame.data.len()), (600, 400, 600 * 400 * 3));
    let png = frame.to_png();
    assert_eq!(&png[1..4], b"PNG");
    assert_eq!(inspector_envs::RgbImage::from_png(&png).unwrap(), frame);
}

#[test]
fn pendulum_remembers_the_clipped_torque_for_rendering() {
    use inspector_envs::pendulum::Pendulum;
    let mut env = Pendulum::new();
    env.reset(Some(0)).unwrap();
    assert_eq!(env.last_u(), None);
    env.step(&[5.0]).unwrap();
    assert_eq!(env.last_u(), Some(2.0));
    let with_arrow = env.render();
    let state = env.state();
    assert_eq!(with_arrow, env.render_state_with_torque(&state, Some(2.0)).unwrap());
    assert_ne!(with_arrow, env.render_state(&state).unwrap());
    env.set_state(&[0.0, 0.0]).unwrap();
    assert_eq!(env.last_u(), None);
}
