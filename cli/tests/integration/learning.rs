//! Learning smoke tests: short fixed-seed runs of SAC and ProtoSAC on Pendulum-v1 must swing the
//! pendulum up. The rest of the suite checks each update against a reference; these fail when
//! the pieces, put together, stop learning (a sign, a target, an optimiser left out).
//!
//! One torch thread and a fixed seed make each run deterministic. An untrained policy scores
//! about −1200 here; both runs scored about −150 when these tests were written, so −400 leaves
//! room for a different CPU's floating-point order while still failing for a policy that has
//! not learned to swing up.

use crate::common::ok;

const THRESHOLD: f64 = -400.0;

/// Trains `algo` for `steps` with `extra` settings and returns the mean return of 5
/// deterministic evaluation episodes (seed 0).
fn learned_return(algo: &str, steps: &str, extra: &[&str]) -> f64 {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    #[rustfmt::skip]
    let mut args = vec![
        "--threads", "1", "train", "--env", "Pendulum-v1", "--algo", algo, "--steps", steps,
        "--seed", "0", "--out", run.to_str().unwrap(), "--eval-episodes", "0", "--record", "none",
        "--hp", "policy_kwargs=dict(net_arch=[64, 64])",
    ];
    args.extend_from_slice(extra);
    ok(&args);
    let model = run.join("agent.safetensors");
    let json = ok(&["eval", "--model", model.to_str().unwrap(), "--episodes", "5", "--seed", "0", "--json"]);
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v["returns"].as_array().map(Vec::len), Some(5), "{v}");
    v["mean"].as_f64().unwrap()
}

#[test]
fn sac_learns_to_swing_the_pendulum_up_in_5000_steps() {
    let mean = learned_return("sac", "5000", &[]);
    assert!(mean > THRESHOLD, "SAC after 5000 steps: mean return {mean:.1}, expected > {THRESHOLD}");
}

#[test]
fn protosac_learns_to_swing_the_pendulum_up_in_6000_steps() {
    // 10 prototypes, a 1000-update warm-up and a smaller f_s keep the run under a minute.
    #[rustfmt::skip]
    let extra = ["--prototypes", "10", "--hp", "warmup_updates=1000", "--hp", "encoder_arch=[64]"];
    let mean = learned_return("protosac", "6000", &extra);
    assert!(mean > THRESHOLD, "ProtoSAC after 6000 steps: mean return {mean:.1}, expected > {THRESHOLD}");
}
