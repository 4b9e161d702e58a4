//! Step-by-step parity with real Gymnasium 1.4.0: every fixture case is replayed through
//! `make_env` + `set_state` + `step`, and observations and rewards must agree within 1e-5 and
//! the terminated/truncated flags exactly, at every step.

use inspector_envs::make_env;

use crate::common::{self, max_abs_diff};

const TOL: f64 = 1e-5;

#[test]
fn native_envs_replay_gymnasium_episodes() {
    let fixture = common::load();
    let (mut max_obs_err, mut max_reward_err) = (0.0f64, 0.0f64);
    // Bit-exact MountainCar observations, per case: only the float32/float64 precision
    // tracking gets these (an all-float64 port matches within 1e-5 but only about half of them).
    let (mut exact, mut total, mut mc_exact, mut mc_total) = (0usize, 0usize, 0usize, 0usize);
    let mut failures = Vec::new();
    for case in &fixture.cases {
        let mut env = make_env(&case.env_id).unwrap();
        env.reset(Some(0)).unwrap();
        let obs0 = env.set_state(&case.initial_state).unwrap();
        let err0 = max_abs_diff(&obs0, &case.initial_obs);
        max_obs_err = max_obs_err.max(err0);
        if err0 > TOL {
            failures.push(format!("{}: initial obs {obs0:?} vs {:?}", case.name, case.initial_obs));
        }
        assert_eq!(case.actions.len(), case.obs.len(), "{}: ragged fixture", case.name);
        for (t, action) in case.actions.iter().enumerate() {
            let step = env.step(action).unwrap();
            let obs_err = max_abs_diff(&step.obs, &case.obs[t]);
            total += 1;
            exact += (step.obs == case.obs[t]) as usize;
            if case.env_id == "MountainCarContinuous-v0" {
                mc_total += 1;
                mc_exact += (step.obs == case.obs[t]) as usize;
            }
            let reward_err = (step.reward - case.rewards[t]).abs();
            max_obs_err = max_obs_err.max(obs_err);
            max_reward_err = max_reward_err.max(reward_err);
            let flags = (step.terminated, step.truncated);
            let want = (case.terminated[t], case.truncated[t]);
            if obs_err > TOL || reward_err > TOL || flags != want {
                failures.push(format!(
                    "{} step {t}: obs {:?} vs {:?}, reward {} vs {}, flags {flags:?} vs {want:?}",
                    case.name, step.obs, case.obs[t], step.reward, case.rewards[t]
                ));
            }
        }
    }
    println!("parity: max |obs error| {max_obs_err:.3e}, max |reward error| {max_reward_err:.3e}, {exact}/{total} observations bit-exact");
    assert!(
        failures.is_empty(),
        "{} mismatches, first: {:#?}",
        failures.len(),
        &failures[..failures.len().min(5)]
    );
    // Leaves room for a platform libm that rounds a cosine differently now and then.
    assert!(
        mc_exact as f64 >= 0.95 * mc_total as f64,
        "only {mc_exact}/{mc_total} MountainCar observations bit-exact: float32 emulation broken?"
    );
}

/// The fixture must keep covering the edges it was written for, or the replay proves little.
#[test]
fn fixture_covers_the_edge_cases() {
    let fixture = common::load();
    let by_env = |id: &'static str| fixture.cases.iter().filter(move |c| c.env_id == id);
    let ends_with = |c: &common::Case, flags: &[bool]| flags.last() == Some(&true) && !c.actions.is_empty();

    // Pendulum: 200-step truncation, out-of-bounds torques, θdot at max_speed.
    assert!(by_env("Pendulum-v1").any(|c| c.actions.len() == 200 && ends_with(c, &c.truncated)));
    assert!(by_env("Pendulum-v1").any(|c| c.actions.iter().any(|a| a[0].abs() > 2.0)));
    assert!(by_env("Pendulum-v1").any(|c| c.obs.iter().any(|o| o[2].abs() == 8.0)));

    // MountainCar: goal reached, 999-step truncation, unclipped penalty, both walls, speed clip.
    let mc = "MountainCarContinuous-v0";
    assert!(by_env(mc).any(|c| ends_with(c, &c.terminated)));
    assert!(by_env(mc).any(|c| c.actions.len() == 999 && ends_with(c, &c.truncated)));
    assert!(by_env(mc).any(|c| {
        c.actions.iter().zip(&c.rewards).any(|(a, r)| a[0].abs() > 1.0 && *r < -0.1 - 1e-9 && *r > -50.0)
    }));
    assert!(by_env(mc).any(|c| c.obs.iter().any(|o| o[0] == -1.2 && o[1] == 0.0)));
    assert!(by_env(mc).any(|c| c.obs.iter().any(|o| o[0] == 0.6)));
    assert!(by_env(mc).any(|c| c.obs.iter().any(|o| o[1] == 0.07)));
}
