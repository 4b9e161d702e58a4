//! The training benchmarks of `protosac-bench` (`throughput` is throughput.rs and anchor.rs)
//! and what they share ([`Timer`], [`throughput_options`]):
//!
//! - `learn`: trains several seeds and reports each one's 30-episode deterministic return;
//! - `recording`: training throughput with recordings (MCAP + Rerun) on vs off.
//!
//! Hyperparameters come from `protosac train`'s own builder ([`hyperparams`]), `--hp` included.

use anyhow::{Context, Result};
use inspector_core::device::parse_device;
use inspector_core::record::RecordSpec;
use inspector_core::train::trainer::PhaseTimes;
use inspector_core::train::{train, TrainCallback, TrainOptions, TrainProgress};
use protosac_cli::cli::args::Steps;
use protosac_cli::cli::train::hyperparams;
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args)]
pub struct LearnArgs {
    #[arg(long, default_value = "Pendulum-v1")]
    env: String,
    #[arg(long, default_value = "sac")]
    algo: String,
    #[arg(long, value_delimiter = ',', default_value = "0,1,2")]
    seeds: Vec<u64>,
    /// Env steps per seed, or `paper` for Table 4's budget (default: the env's `n_timesteps`).
    #[arg(long)]
    steps: Option<Steps>,
    #[arg(long, default_value_t = 30)]
    episodes: usize,
    /// Pass mark for each seed's mean return (negative values are fine: --threshold -200).
    #[arg(long)]
    threshold: Option<f64>,
    #[arg(long, default_value = "recordings/bench")]
    out: PathBuf,
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Also keep checkpoints/step_N.safetensors every N steps.
    #[arg(long, default_value_t = 0)]
    checkpoint_every: usize,
    /// Evaluate every N steps during training, as `train --eval-freq` (default: the
    /// env's budget / 20); each seed reports its final model and its best evaluation.
    #[arg(long)]
    eval_freq: Option<usize>,
    /// Overrides as `train --hp` (e.g. learning_starts=1000 for a 5k-step run).
    #[arg(long = "hp", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
}

#[derive(clap::Args)]
pub struct RecordingArgs {
    #[arg(long, default_value = "Pendulum-v1")]
    env: String,
    #[arg(long, default_value = "protosac")]
    algo: String,
    /// Env steps timed after learning starts, per run.
    #[arg(long, default_value_t = 2000)]
    steps: usize,
    /// Record updates and prototypes every N updates (as `train --record-every`).
    #[arg(long, default_value_t = 100)]
    record_every: u64,
    /// Off/on pairs to run.
    #[arg(long, default_value_t = 2)]
    repeats: usize,
    /// Overrides as `train --hp` (e.g. replace_every_episodes=2 to include replacements).
    #[arg(long = "hp", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
    #[arg(long, default_value = "cpu")]
    device: String,
}

/// Records when learning starts so throughput excludes the random warm-up.
#[derive(Default)]
pub(crate) struct Timer {
    learn_start: Option<(Instant, u64)>,
    end: Option<(Instant, u64)>,
    /// Env steps/s of each `TIMER_WINDOW` steps after learning starts.
    pub window_rates: Vec<f64>,
    window_start: Option<(Instant, u64)>,
    /// The loop's phase times when learning started and at the last step.
    phases: [PhaseTimes; 2],
}

impl Timer {
    /// (time, run step) when learning started and at the last step.
    pub fn learning_span(&self) -> Result<((Instant, u64), (Instant, u64))> {
        self.learn_start.zip(self.end).context("no update ran: --steps must be at least 1")
    }

    /// The loop's time per phase over the learning span.
    pub fn learning_phases(&self) -> PhaseTimes {
        self.phases[1].since(&self.phases[0])
    }
}

/// Steps per window of [`Timer::window_rates`].
pub(crate) const TIMER_WINDOW: u64 = 200;

impl TrainCallback for Timer {
    fn on_step(&mut self, p: &TrainProgress) {
        let now = (Instant::now(), p.run_steps);
        if p.updates > 0 && self.learn_start.is_none() {
            self.learn_start = Some(now);
            self.window_start = Some(now);
            self.phases[0] = p.phases;
        }
        if let Some((t0, s0)) = self.window_start {
            if now.1 - s0 >= TIMER_WINDOW {
                self.window_rates.push((now.1 - s0) as f64 / (now.0 - t0).as_secs_f64());
                self.window_start = Some(now);
            }
        }
        self.end = Some(now);
        self.phases[1] = p.phases;
    }
}

/// The median of `v` (NaN when empty).
pub(crate) fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

/// Options for a throughput measurement: 1 gradient step per env step, batch 256,
/// [256, 256] networks, no evaluation, then `extra` (`--hp` of `bench recording`, which may
/// override any of these). ProtoSAC runs without its critic-only warm-up so that every timed
/// step includes the actor update (the expensive phase).
pub(crate) fn throughput_options(
    env_id: &str,
    algo: &str,
    steps: usize,
    device: tch::Device,
    out: PathBuf,
    extra: &[String],
) -> Result<TrainOptions> {
    let mut over = vec![
        "train_freq=1".to_string(),
        "gradient_steps=1".into(),
        "batch_size=256".into(),
        "warmup_updates=0".into(),
        // Only the layer sizes: any other policy_kwargs of the env (log_std_init) stay.
        "policy_kwargs=dict(net_arch=[256, 256])".into(),
    ];
    over.extend_from_slice(extra);
    let algo: inspector_core::checkpoint::Algo = algo.parse().map_err(anyhow::Error::msg)?;
    let (hp, proto) = hyperparams(env_id, algo, None, &over)?;
    let steps = hp.learning_starts + steps;
    Ok(TrainOptions { steps, device, ..TrainOptions::new(env_id, algo, out, hp, proto) })
}

pub fn learn(a: LearnArgs) -> Result<()> {
    let LearnArgs {
        env,
        algo,
        seeds,
        steps,
        episodes,
        threshold,
        out,
        device,
        checkpoint_every,
        eval_freq,
        overrides,
    } = a;
    let env_id = env.as_str();
    let algo: inspector_core::checkpoint::Algo = algo.parse().map_err(anyhow::Error::msg)?;
    let device = parse_device(&device)?;
    let (hp, proto) = hyperparams(env_id, algo, None, &overrides)?;
    let steps = Steps::resolve(steps, env_id, hp.n_timesteps)?;
    let eval_freq = eval_freq.unwrap_or(inspector_core::hyperparams::default_eval_freq(&hp));
    let mut rows = Vec::new();
    for &seed in &seeds {
        let dir = out.join(format!("{env_id}-{algo}-seed{seed}"));
        let opts = TrainOptions {
            steps,
            seed,
            device,
            checkpoint_every,
            eval_freq,
            eval_episodes: episodes,
            record: RecordSpec::default(),
            ..TrainOptions::new(env_id, algo, dir, hp.clone(), proto.clone())
        };
        let s = train(&opts, &mut ())?;
        let e = s.eval.clone().context("--episodes 0: nothing evaluated")?;
        println!(
            "seed {seed}: final model {:.2} ± {:.2} over {episodes} episodes after {} steps ({:.1} s, {:.1} env steps/s){}",
            e.mean,
            e.std,
            s.steps,
            s.run_seconds,
            s.steps_per_second,
            threshold.map(|t| if e.mean >= t { "  PASS" } else { "  FAIL" }).unwrap_or("")
        );
        rows.push(e.mean);
        if let Some(b) = &s.best {
            println!(
                "  seed {seed}: best evaluation at step {} of {}: {:.2} ± {:.2} ({} evaluations, {:.1} s, {:.1}% of the run)",
                b.step,
                s.steps,
                b.mean,
                b.std,
                s.evaluations,
                s.eval_seconds,
                s.eval_percent()
            );
        }
    }
    let (m, sd) = inspector_core::eval::mean_std(&rows);
    println!("bench learn: {algo} on {env_id}, {steps} steps: across seeds {m:.2} ± {sd:.2}");
    Ok(())
}

/// Throughput with recordings off and on, in interleaved pairs so that drifts in machine
/// load hit both alike: learning-phase env steps/s and whole-run wall time.
pub fn recording(a: RecordingArgs) -> Result<()> {
    let RecordingArgs { env, algo, steps, record_every, repeats, overrides, device } = a;
    let (env_id, algo) = (env.as_str(), algo.as_str());
    let device = parse_device(&device)?;
    println!(
        "bench recording: {env_id} {algo}, {steps} timed steps per run, record every {record_every} updates, {repeats} off/on pairs, torch threads {}",
        tch::get_num_threads()
    );
    let mut rows: [Vec<(f64, f64)>; 2] = [Vec::new(), Vec::new()];
    for r in 0..repeats.max(1) {
        for on in [false, true] {
            let dir = tempdir()?.join(format!("rec-{r}-{on}"));
            let mut opts = throughput_options(env_id, algo, steps, device, dir.clone(), &overrides)?;
            opts.record = if on {
                RecordSpec { every_updates: record_every, ..RecordSpec::default() }
            } else {
                RecordSpec::none()
            };
            let mut timer = Timer::default();
            let summary = train(&opts, &mut timer)?;
            let size: u64 = ["run.mcap", "run.rrd"]
                .iter()
                .filter_map(|f| std::fs::metadata(dir.join(f)).ok())
                .map(|m| m.len())
                .sum();
            let _ = std::fs::remove_dir_all(&dir);
            let ((t0, s0), (t1, s1)) = timer.learning_span()?;
            let sps = (s1 - s0) as f64 / (t1 - t0).as_secs_f64();
            // Other processes on the machine show here (1-minute load average, Linux).
            let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
            println!(
                "  run {r} recording {:>3}: {sps:6.1} env steps/s while learning, whole run {:.2} s, files {:.1} KiB, load {}",
                if on { "on" } else { "off" },
                summary.run_seconds,
                size as f64 / 1024.0,
                load.split_whitespace().next().unwrap_or("?")
            );
            rows[on as usize].push((sps, summary.run_seconds));
        }
    }
    // Each pair ran back to back, so its ratio is the least disturbed by other load.
    let mut ratios: Vec<f64> = rows[0].iter().zip(&rows[1]).map(|(off, on)| on.0 / off.0).collect();
    ratios.sort_by(f64::total_cmp);
    let k = ratios.len();
    let median = if k % 2 == 1 { ratios[k / 2] } else { 0.5 * (ratios[k / 2 - 1] + ratios[k / 2]) };
    let mean = |v: &[(f64, f64)], f: fn(&(f64, f64)) -> f64| v.iter().map(f).sum::<f64>() / v.len() as f64;
    let (off_sps, on_sps) = (mean(&rows[0], |r| r.0), mean(&rows[1], |r| r.0));
    let (off_s, on_s) = (mean(&rows[0], |r| r.1), mean(&rows[1], |r| r.1));
    println!(
        "  recording on/off throughput per pair: {}; median {:+.1}%",
        ratios.iter().map(|r| format!("{:+.1}%", 100.0 * (r - 1.0))).collect::<Vec<_>>().join(", "),
        100.0 * (median - 1.0)
    );
    println!(
        "  means: off {off_sps:.1} vs on {on_sps:.1} env steps/s while learning; whole run {off_s:.2} vs {on_s:.2} s ({:+.1}%)",
        100.0 * (on_s / off_s - 1.0)
    );
    Ok(())
}

/// A scratch directory of this process (the runs' checkpoints are not kept).
pub(crate) fn tempdir() -> Result<PathBuf> {
    let d = std::env::temp_dir().join(format!("protosac-bench-{}", std::process::id()));
    std::fs::create_dir_all(&d)?;
    Ok(d)
}
