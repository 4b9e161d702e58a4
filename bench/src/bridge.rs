//! `protosac-bench bridge`: the Gymnasium bridge's overhead and the bridged envs' speed.
//!
//! Pendulum-v1 native vs `gym:Pendulum-v1` through the [`Env`] trait (one pipe round trip per
//! step) and through the vectorised [`GymBridge`] (K copies per round trip), random actions;
//! the bridge's cost per step against one training update measured in the same run; then env
//! steps/s of the bridged paper envs.

use anyhow::Result;
use inspector_core::envs::bridge::GymBridge;
use inspector_core::envs::make_env;
use inspector_core::envs::Env;
use inspector_core::train::{PrototypeContext, ReplayBuffer};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::{Duration, Instant};

#[derive(clap::Args)]
pub struct BridgeBenchArgs {
    /// Env steps per Pendulum measurement.
    #[arg(long, default_value_t = 5000)]
    steps: usize,
    /// Env copies of the vectorised measurement.
    #[arg(long, default_value_t = 8)]
    copies: usize,
    /// Bridged envs whose steps/s to print (each runs for up to --seconds or --steps).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "InvertedPendulum-v5,Hopper-v5,HalfCheetah-v5,Humanoid-v5,LunarLanderContinuous-v3,CarRacing-v3"
    )]
    envs: Vec<String>,
    #[arg(long, default_value_t = 5.0)]
    seconds: f64,
    /// Algorithms whose one-update time the bridge's cost is compared with.
    #[arg(long, value_delimiter = ',', default_value = "sac,protosac")]
    algo: Vec<String>,
}

/// Random-action steps/s through the `Env` trait, resetting at episode ends.
fn env_sps(env: &mut dyn Env, steps: usize, budget: Duration, rng: &mut ChaCha8Rng) -> Result<(f64, usize)> {
    let space = env.action_space().clone();
    env.reset(Some(0))?;
    let t = Instant::now();
    let mut n = 0;
    while n < steps && t.elapsed() < budget {
        let a: Vec<f32> = (0..space.dim()).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let s = env.step(&space.unscale(&a))?;
        n += 1;
        if s.terminated || s.truncated {
            env.reset(None)?;
        }
    }
    Ok((n as f64 / t.elapsed().as_secs_f64(), n))
}

pub fn run(a: BridgeBenchArgs) -> Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let long = Duration::from_secs(3600);
    println!("bench bridge: random actions, {} steps per Pendulum measurement", a.steps);

    let mut native = make_env("Pendulum-v1")?;
    let (native_sps, _) = env_sps(native.as_mut(), a.steps * 20, long, &mut rng)?;
    let t = Instant::now();
    let mut bridged = make_env("gym:Pendulum-v1")?;
    let start_s = t.elapsed().as_secs_f64();
    env_sps(bridged.as_mut(), 200, long, &mut rng)?; // warm-up
    let (bridged_sps, _) = env_sps(bridged.as_mut(), a.steps, long, &mut rng)?;
    drop(bridged);

    let k = a.copies.max(1);
    let mut vec = GymBridge::spawn("Pendulum-v1", k)?;
    vec.reset(&vec![None; k])?;
    let rounds = (a.steps / k).max(1);
    let t = Instant::now();
    for _ in 0..rounds {
        let acts: Vec<Vec<f32>> = (0..k).map(|_| vec![rng.gen_range(-2.0..2.0)]).collect();
        let steps = vec.step(&acts)?;
        if steps[0].truncated {
            vec.reset(&vec![None; k])?;
        }
    }
    let vec_sps = (rounds * k) as f64 / t.elapsed().as_secs_f64();
    drop(vec);

    let native_us = 1e6 / native_sps;
    let bridged_us = 1e6 / bridged_sps;
    let cost_us = bridged_us - native_us;
    let vec_cost_us = 1e6 / vec_sps - native_us;
    println!("  Pendulum-v1 native:             {native_sps:>10.0} env steps/s ({native_us:.2} us/step)");
    println!(
        "  gym:Pendulum-v1 (Env, 1 copy):  {bridged_sps:>10.0} env steps/s ({bridged_us:.1} us/step; worker start {start_s:.2} s)"
    );
    println!(
        "  gym:Pendulum-v1 ({k} copies):     {vec_sps:>10.0} env steps/s ({:.1} us/step)",
        1e6 / vec_sps
    );
    println!("  bridge cost per step: {cost_us:.1} us (1 copy), {vec_cost_us:.1} us ({k} copies)");

    // One training update, as `bench throughput` measures it (batch 256, [256, 256]).
    let device = tch::Device::Cpu;
    let (od, ad) = (native.observation_space().dim(), native.action_space().dim());
    for algo in &a.algo {
        let dir = crate::training::tempdir()?;
        let opts = crate::training::throughput_options("Pendulum-v1", algo, 0, device, dir.clone(), &[])?;
        let _ = std::fs::remove_dir_all(&dir);
        let mut agent = inspector_core::train::make_agent(&opts, native.as_ref())?;
        let mut rb = ReplayBuffer::new(10_000, od, ad);
        for i in 0..10_000 {
            let o: Vec<f32> = (0..od).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let act: Vec<f32> = (0..ad).map(|_| rng.gen_range(-1.0..1.0)).collect();
            rb.add(&o, &o, &act, rng.gen_range(-10.0..0.0), false, i);
        }
        let mut ctx =
            PrototypeContext { buffer: &rb, step: 0, episodes: 0, episode_ended: false, rng: &mut rng };
        agent.manage_prototypes(&mut ctx);
        for _ in 0..20 {
            agent.update(&rb.sample(256, &mut rng, device));
        }
        let n = 200;
        let t = Instant::now();
        for _ in 0..n {
            agent.update(&rb.sample(256, &mut rng, device));
        }
        let update_us = t.elapsed().as_secs_f64() * 1e6 / n as f64;
        let ratio = cost_us / update_us;
        println!(
            "  one {algo} update: {:.3} ms; bridge cost / update = {:.4} ({}: below 0.1)",
            update_us / 1e3,
            ratio,
            if ratio < 0.1 { "PASS" } else { "FAIL" }
        );
    }

    let budget = Duration::from_secs_f64(a.seconds);
    for id in &a.envs {
        let t = Instant::now();
        let mut env = make_env(id)?;
        let start_s = t.elapsed().as_secs_f64();
        env_sps(env.as_mut(), 100, long, &mut rng)?;
        let (sps, n) = env_sps(env.as_mut(), a.steps * 4, budget, &mut rng)?;
        println!(
            "  {id:<26} {sps:>8.0} env steps/s through the bridge ({n} steps; obs {}, act {}; worker start {start_s:.2} s)",
            env.observation_space().dim(),
            env.action_space().dim()
        );
    }
    Ok(())
}
