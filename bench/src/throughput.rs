//! `protosac-bench throughput`: training speed, and where its time goes.
//!
//! In process: env steps/s of training with one gradient step per env step (overall, and the
//! median of 200-step windows, which a busy moment on the machine moves less), the loop's time
//! per env step by phase (update, action, env step, buffer, sampling, prototypes, recording,
//! the rest: `PhaseTimes`), and one update and one action selection timed in isolation (for
//! SAC also the autograd update's time, beside the two-thread update it uses). Then whole
//! processes against Stable-Baselines3 SAC in the same run (anchor.rs). The first line names
//! the machine, so that every figure does.

use crate::anchor::{self, WholeRuns};
use crate::training::{median, tempdir, throughput_options, Timer, TIMER_WINDOW};
use anyhow::Result;
use inspector_core::device::parse_device;
use inspector_core::envs::make_env;
use inspector_core::policy::cnn::ImageEncoderSpec;
use inspector_core::train::trainer::PhaseTimes;
use inspector_core::train::{make_agent, train, Agent, PrototypeContext, ReplayBuffer, SacAgent};
use rand::{Rng, SeedableRng};
use std::time::Instant;

#[derive(clap::Args)]
pub struct ThroughputArgs {
    #[arg(long, default_value = "Pendulum-v1")]
    env: String,
    #[arg(long, value_delimiter = ',', default_value = "sac,protosac")]
    algo: Vec<String>,
    /// Env steps timed after learning starts (in process).
    #[arg(long, default_value_t = 2000)]
    steps: usize,
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Whole-process runs of `protosac train`, each against SB3 SAC at the same step count:
    /// ALGO=STEPS comma-separated, or `none`.
    #[arg(long, default_value = "sac=3000,protosac=8000")]
    whole: WholeRuns,
    /// Interleaved (ours, SB3) rounds of the whole-process runs.
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    /// Also run K copies of each whole-process run at once (K > 1), each against its idle speed.
    #[arg(long, default_value_t = 1)]
    concurrent: usize,
    /// Skip Stable-Baselines3 (the whole-process runs of ours still run).
    #[arg(long)]
    no_anchor: bool,
}

/// The machine every figure ran on: CPU model, torch threads, and the OpenMP / MKL variables set.
fn machine() -> String {
    let mut vars: Vec<String> = std::env::vars()
        .filter(|(k, _)| k.starts_with("OMP_") || k.starts_with("MKL_"))
        .map(|(k, v)| format!("{k}={v}"))
        .collect();
    vars.sort();
    let vars = if vars.is_empty() { "no OMP_*/MKL_* set".to_string() } else { vars.join(" ") };
    format!(
        "machine: {}, torch threads {}, {vars}",
        inspector_core::runtime::cpu_model(),
        tch::get_num_threads()
    )
}

/// The loop's time per env step by phase, in ms; `other` is what no phase covers.
fn phase_line(p: &PhaseTimes, steps: u64) -> String {
    let ms = |s: f64| 1e3 * s / steps.max(1) as f64;
    let mut parts: Vec<String> = p
        .phases()
        .iter()
        .filter(|(n, s)| *n != "checkpoints_eval" || *s > 0.0)
        .map(|(n, s)| format!("{n} {:.3}", ms(*s)))
        .collect();
    parts.push(format!("other {:.3}", ms(p.other)));
    format!("per env step (ms): {}; total {:.3}", parts.join(", "), ms(p.total_loop))
}

/// `threads`: `--threads`, handed on to the whole-process runs when given.
pub fn throughput(a: ThroughputArgs, threads: Option<i32>) -> Result<()> {
    let ThroughputArgs {
        env,
        algo: algos,
        steps,
        device: device_name,
        whole,
        repeats,
        concurrent,
        no_anchor,
    } = a;
    println!("{}", machine());
    // Before the long in-process part: a missing anchor fails at once.
    let anchor = if no_anchor || whole.0.is_empty() { None } else { Some(anchor::find_anchor()?) };
    let env_id = env.as_str();
    let device = parse_device(&device_name)?;
    let env = make_env(env_id)?;
    let (od, ad) = (env.observation_space().dim(), env.action_space().dim());
    println!(
        "bench throughput: {env_id}, batch 256, net [256, 256], 1 gradient step per env step, device {device:?}, torch threads {}",
        tch::get_num_threads()
    );
    let mut ms_per_step = Vec::new();
    for algo in &algos {
        let dir = tempdir()?;
        let opts = throughput_options(env_id, algo, steps, device, dir.clone(), &[])?;
        let mut timer = Timer::default();
        train(&opts, &mut timer)?;
        let _ = std::fs::remove_dir_all(&dir);
        let ((t0, s0), (t1, s1)) = timer.learning_span()?;
        let train_sps = (s1 - s0) as f64 / (t1 - t0).as_secs_f64();

        // The same update and action selection in isolation, on a synthetic buffer.
        let mut agent = make_agent(&opts, env.as_ref())?;
        let mut rb = ReplayBuffer::new(10_000, od, ad);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        for k in 0..10_000 {
            let o: Vec<f32> = (0..od).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let a: Vec<f32> = (0..ad).map(|_| rng.gen_range(-1.0..1.0)).collect();
            rb.add(&o, &o, &a, rng.gen_range(-10.0..0.0), false, k);
        }
        let mut ctx =
            PrototypeContext { buffer: &rb, step: 0, episodes: 0, episode_ended: false, rng: &mut rng };
        agent.manage_prototypes(&mut ctx);
        // SAC: the same step through autograd too, for comparison with the two-thread update.
        let mut autograd = match algo.as_str() {
            "sac" if ImageEncoderSpec::of_env(env.as_ref()).is_none() => {
                let mut sac = SacAgent::new(od as i64, ad as i64, &opts.hyperparams, None, device)?;
                let parallel = sac.uses_parallel_update();
                sac.set_parallel_update(false);
                parallel.then_some(sac)
            }
            _ => None,
        };
        // Updates are timed in windows, the agents' windows interleaved so that both see the
        // same load on the machine; each figure is the median window.
        let (windows, per_window) = (10, 30);
        let mut agents: Vec<&mut dyn Agent> = vec![agent.as_mut()];
        if let Some(sac) = autograd.as_mut() {
            agents.push(sac);
        }
        let mut times = vec![Vec::new(); agents.len()];
        for a in agents.iter_mut() {
            for _ in 0..20 {
                a.update(&rb.sample(256, &mut rng, device));
            }
        }
        for _ in 0..windows {
            for (a, t_ms) in agents.iter_mut().zip(times.iter_mut()) {
                let t = Instant::now();
                for _ in 0..per_window {
                    a.update(&rb.sample(256, &mut rng, device));
                }
                t_ms.push(t.elapsed().as_secs_f64() * 1e3 / per_window as f64);
            }
        }
        let mut medians = times.into_iter().map(median);
        let update_ms = medians.next().expect("one agent timed");
        let autograd_ms = medians.next();
        let obs = tch::Tensor::from_slice(&rb.observation(0)).view([1, od as i64]).to_device(device);
        let t = Instant::now();
        for _ in 0..2000 {
            let _ = Vec::<f32>::try_from(agent.act(&obs, false).flatten(0, -1));
        }
        let act_us = t.elapsed().as_secs_f64() * 1e6 / 2000.0;
        let autograd = autograd_ms.map(|ms| format!(", autograd {ms:.3} ms")).unwrap_or_default();
        println!(
            "  {algo:>8}: training {train_sps:6.1} env steps/s ({:.3} ms/step over {} steps; median of {}-step windows {:.1}) | one update {update_ms:.3} ms{autograd} (median of {windows}×{per_window}) | one action {act_us:.1} us",
            1e3 / train_sps,
            s1 - s0,
            TIMER_WINDOW,
            median(std::mem::take(&mut timer.window_rates)),
        );
        println!("            {}", phase_line(&timer.learning_phases(), s1 - s0));
        ms_per_step.push((algo.clone(), 1e3 / train_sps));
    }
    if let (Some((_, sac)), Some((_, proto))) =
        (ms_per_step.iter().find(|(a, _)| a == "sac"), ms_per_step.iter().find(|(a, _)| a == "protosac"))
    {
        println!("  protosac / sac time per env step: {:.2}x", proto / sac);
    }
    let settings =
        anchor::Settings { env: env_id, device: &device_name, threads, repeats, concurrent, anchor };
    anchor::whole_process(&settings, &whole.0)
}
