//! The training loop (SB3 `OffPolicyAlgorithm.learn` / `collect_rollouts` semantics):
//!
//! - uniform random actions while `num_timesteps < learning_starts`, the stochastic policy
//!   after; buffer actions are stored in [-1, 1], env actions rescaled to the bounds;
//! - every `train_freq` env steps, once `num_timesteps > learning_starts`, `gradient_steps`
//!   SAC updates;
//! - a truncated episode bootstraps (the buffer stores `terminated` as done);
//! - checkpoints `agent.safetensors` (latest) and `checkpoints/step_N.safetensors` every
//!   `checkpoint_every` steps and at the end (also after a requested stop, e.g. Ctrl-C);
//! - deterministic evaluations every `eval_freq` steps and at the end, `evaluations.csv` and
//!   the best model so far as `best.safetensors` ([`super::evaluation`]);
//! - recordings (`run.mcap`, `run.rrd`; see [`crate::record`]) through the [`Recorder`]
//!   interface: episodes, update statistics and prototype snapshots every
//!   `record.every_updates` updates, prototype events with images of the new source states,
//!   the evaluation. Recording reads the agent only (no random draws), so it leaves training
//!   unchanged, and a failing sink stops with a warning while training goes on.

use super::agent::UpdateStats;
use super::agent::{Agent, AgentEvent, PrototypeContext};
use super::evaluation::Evaluator;
use super::protosac::ProtoSacAgent;
use super::replay_buffer::ReplayBuffer;
use super::sac::SacAgent;
use crate::checkpoint::{self, Algo, CheckpointConfig, Evaluation, FORMAT_VERSION};
use crate::envs::{make_env, BoxSpace, Env};
use crate::error::{CoreError, Result};
use crate::eval::EvalResult;
use crate::hyperparams::{ProtoHyperparams, SacHyperparams};
use crate::policy::cnn::ImageEncoderSpec;
use crate::record::{self, EpisodeRecord, FanOut, RecordSpec, Recorder, RunInfo, UpdateRecord};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;
use tch::{Device, Tensor};

pub struct TrainOptions {
    pub env_id: String,
    pub algo: Algo,
    /// Env steps to take in this run (added to a resumed checkpoint's steps, as SB3's
    /// `reset_num_timesteps=False`).
    pub steps: usize,
    pub seed: u64,
    pub out_dir: PathBuf,
    pub hyperparams: SacHyperparams,
    /// ProtoSAC's own hyperparameters (ignored by SAC).
    pub proto: ProtoHyperparams,
    pub device: Device,
    /// Write `checkpoints/step_N.safetensors` every this many env steps (0: only at the end).
    pub checkpoint_every: usize,
    /// Evaluate every this many env steps (0: only at the end), as SB3's `EvalCallback`.
    pub eval_freq: usize,
    /// Deterministic episodes of each evaluation, the periodic ones and the final one
    /// (0: no evaluation at all).
    pub eval_episodes: usize,
    pub resume: Option<PathBuf>,
    /// Set by the caller (e.g. on Ctrl-C) to stop after the current step and save.
    pub stop: Arc<AtomicBool>,
    /// Recordings to write into `out_dir` ([`RecordSpec::default`]: MCAP and Rerun).
    pub record: RecordSpec,
}

/// What a callback sees after every env step.
#[derive(Clone, Debug, Default)]
pub struct TrainProgress {
    pub step: u64,
    pub run_steps: u64,
    pub total_run_steps: u64,
    pub episodes: u64,
    pub last_episode_return: Option<f64>,
    pub updates: u64,
    pub last_update: Option<UpdateStats>,
}

pub trait TrainCallback {
    /// Called once the options are validated and the env and agent are built.
    fn on_start(&mut self, _opts: &TrainOptions) {}
    fn on_step(&mut self, _p: &TrainProgress) {}
    fn on_episode(&mut self, _p: &TrainProgress, _episode_return: f64, _length: usize) {}
    fn on_checkpoint(&mut self, _path: &Path) {}
    fn on_eval_start(&mut self, _episodes: usize) {}
    /// After each evaluation, periodic or final.
    fn on_evaluation(&mut self, _e: &Evaluation) {}
    fn on_agent_event(&mut self, _event: &AgentEvent) {}
}

impl TrainCallback for () {}

#[derive(Clone, Debug)]
pub struct TrainSummary {
    pub checkpoint: PathBuf,
    pub steps: u64,
    pub episodes: u64,
    pub episode_returns: Vec<f64>,
    /// Wall time of the training loop, evaluations during it included.
    pub run_seconds: f64,
    /// Env steps per second of training alone (the loop's time less its evaluations').
    pub steps_per_second: f64,
    /// The final model's evaluation.
    pub eval: Option<EvalResult>,
    /// Wall time of the whole call, the final evaluation included.
    pub wall_seconds: f64,
    /// Evaluations run (the final one included) and the wall time they took.
    pub evaluations: usize,
    pub eval_seconds: f64,
    /// The best evaluation of this run so far (`best.safetensors`).
    pub best: Option<Evaluation>,
    pub stopped_early: bool,
    /// The recordings written to the end (a sink that failed is not listed).
    pub recordings: Vec<String>,
}

impl TrainSummary {
    /// Evaluation's share of the whole call's wall time, in percent.
    pub fn eval_percent(&self) -> f64 {
        100.0 * self.eval_seconds / self.wall_seconds.max(1e-9)
    }
}

/// The agent `opts` asks for on `env`'s spaces; frames (H × W × C in [0, 255], e.g.
/// CarRacing-v3) get a CNN encoder (policy/cnn.rs).
pub fn make_agent(opts: &TrainOptions, env: &dyn Env) -> Result<Box<dyn Agent>> {
    let (od, ad) = (env.observation_space().dim() as i64, env.action_space().dim() as i64);
    let image = ImageEncoderSpec::of_env(env);
    let (hp, image) = (&opts.hyperparams, image.as_ref());
    Ok(match opts.algo {
        Algo::Sac => Box::new(SacAgent::new(od, ad, hp, image, opts.device)?),
        Algo::ProtoSac => Box::new(ProtoSacAgent::new(od, ad, hp, &opts.proto, image, opts.device)?),
        other => {
            return Err(CoreError::Invalid(format!(
                "`{other}` is distilled, not trained by RL (`protosac distill`); train sac or protosac"
            )))
        }
    })
}

pub fn train(opts: &TrainOptions, cb: &mut dyn TrainCallback) -> Result<TrainSummary> {
    let hp = &opts.hyperparams;
    hp.validate()?;
    let mut env = make_env(&opts.env_id)?;
    let obs_space = env.observation_space().clone();
    let act_space = env.action_space().clone();
    let (od, ad) = (obs_space.dim(), act_space.dim());

    tch::manual_seed(opts.seed as i64);
    let mut agent = make_agent(opts, env.as_ref())?;
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0x5ac0_5ac0);
    let (mut num_timesteps, mut episodes) = (0u64, 0u64);
    // Training time of the checkpoint resumed from (config.train_seconds); `None` when it
    // was trained without recording it, so the total is unknown rather than too small.
    let mut prior_train_seconds = Some(0.0f64);
    let cpu = crate::runtime::cpu_model();
    // A resumed run has no replay buffer: learn only once it holds a batch again.
    let mut min_buffer = 1usize;
    if let Some(path) = &opts.resume {
        let (cfg, tensors) = checkpoint::load(path)?;
        checkpoint::expect_algo(path, &cfg, &[agent.algo()])?;
        if cfg.env_id != opts.env_id {
            return Err(CoreError::checkpoint(
                path,
                format!("was trained on {}, not {}", cfg.env_id, opts.env_id),
            ));
        }
        if cfg.architecture != agent.architecture() {
            return Err(CoreError::checkpoint(
                path,
                "network architecture differs from the hyperparameters given",
            ));
        }
        agent.load_state_dict(&tensors)?;
        agent.set_n_updates(cfg.updates);
        prior_train_seconds = if cfg.step == 0 { Some(0.0) } else { cfg.train_seconds };
        num_timesteps = cfg.step;
        episodes = cfg.episodes;
        min_buffer = hp.batch_size.max(hp.learning_starts);
    }

    cb.on_start(opts);
    let ckpt_dir = opts.out_dir.join("checkpoints");
    std::fs::create_dir_all(&ckpt_dir).map_err(|e| CoreError::io(&ckpt_dir, e))?;
    let latest = opts.out_dir.join("agent.safetensors");
    let events_path = opts.out_dir.join("prototype_events.jsonl");
    let run =
        RunInfo { env_id: opts.env_id.clone(), algo: opts.algo, seed: opts.seed, start_step: num_timesteps };
    let mut recorder = record::open(&opts.record, &opts.out_dir, &run);
    if recorder.is_active() {
        // Source-state images come from a second instance of the env's renderer.
        let renderer = make_env(&opts.env_id)?;
        recorder.render_sources_with(Box::new(move |s| renderer.render_obs(s).ok().map(|i| i.to_png())));
    }
    let record_every = opts.record.every_updates;
    let mut recorded_block = agent.n_updates().checked_div(record_every).unwrap_or(0);
    // Writes `agent.safetensors`, and `checkpoints/step_N.safetensors` when `keep`; returns
    // what it wrote, for an evaluation of that same model.
    let save = |agent: &dyn Agent,
                buffer: &ReplayBuffer,
                step: u64,
                episodes: u64,
                keep: bool,
                train_seconds: f64|
     -> Result<Saved> {
        let mut config = checkpoint_config(opts, agent, &obs_space, &act_space, step, episodes);
        config.train_seconds = prior_train_seconds.map(|s| s + train_seconds);
        config.train_cpu = Some(cpu.clone());
        let tensors = agent.state_dict(Some(buffer));
        let bytes = checkpoint::encode(&latest, &tensors, &config)?;
        let step_path = keep.then(|| ckpt_dir.join(format!("step_{step}.safetensors")));
        if let Some(p) = &step_path {
            checkpoint::write_atomic(p, &bytes)?;
        }
        checkpoint::write_atomic(&latest, &bytes)?;
        Ok(Saved { tensors, config, step_path })
    };
    let mut evaluator = (opts.eval_episodes > 0).then(|| {
        let seed = opts.seed + EVAL_SEED_OFFSET;
        Evaluator::new(&opts.out_dir, opts.eval_freq as u64, opts.eval_episodes, seed, opts.resume.is_some())
    });
    let evaluate_saved = |ev: &mut Evaluator,
                          saved: &Saved,
                          recorder: &mut FanOut,
                          cb: &mut dyn TrainCallback,
                          run_seconds: f64|
     -> Result<Evaluation> {
        let e = ev.evaluate(&latest, &saved.tensors, &saved.config, opts.device, run_seconds)?;
        let _ = recorder.eval(e.step, &e);
        cb.on_evaluation(&e);
        Ok(e)
    };

    let mut buffer = ReplayBuffer::new(hp.buffer_size, od, ad);
    if agent.architecture().image_encoder.is_some() {
        // Frames are bytes: a quarter of the memory, as SB3 keeps the space's uint8.
        buffer = buffer.with_pixel_storage();
    }
    let mut obs = env.reset(Some(opts.seed))?;
    let (mut ep_return, mut ep_len) = (0.0f64, 0usize);
    let mut progress = TrainProgress {
        step: num_timesteps,
        total_run_steps: opts.steps as u64,
        episodes,
        updates: agent.n_updates(),
        ..Default::default()
    };
    let mut episode_returns = Vec::new();
    let learning_starts = hp.learning_starts as u64;
    let started = Instant::now();
    let mut monitor = Monitor::open(&opts.out_dir.join("monitor.csv"));
    let mut stopped_early = false;
    // The latest checkpoint written in the loop, so that the end need not write it again.
    let mut last_save: Option<Saved> = None;
    if opts.resume.is_some() && recorder.is_active() {
        // A resumed agent already has its prototypes: record them and their source images.
        if let Some(p) = one_thread(|| agent.prototype_snapshot(&buffer, &act_space)) {
            for (i, state) in p.source_states.iter().enumerate() {
                if let Some(state) = state {
                    recorder.source_state(num_timesteps, i, p.source_steps[i].unwrap_or(0), state);
                }
            }
            let _ = recorder.prototypes(num_timesteps, &p);
        }
    }

    for run_step in 0..opts.steps as u64 {
        if opts.stop.load(Ordering::Relaxed) {
            stopped_early = true;
            break;
        }
        // gSDE (SB3 `collect_rollouts`): a new noise matrix at each rollout start (a rollout is
        // `train_freq` steps) and every `sde_sample_freq` steps within it.
        if hp.use_sde {
            let in_rollout = run_step % hp.train_freq as u64;
            let every = hp.sde_sample_freq;
            if in_rollout == 0 || (every > 0 && in_rollout.is_multiple_of(every as u64)) {
                agent.reset_noise();
            }
        }
        // SB3 `_sample_action`: random before learning_starts (fresh runs only).
        let buffer_action: Vec<f32> = if num_timesteps < learning_starts
            && opts.resume.is_none()
            && !(hp.use_sde && hp.use_sde_at_warmup)
        {
            let a: Vec<f32> =
                act_space.low.iter().zip(&act_space.high).map(|(&lo, &hi)| rng.gen_range(lo..=hi)).collect();
            act_space.scale(&a)
        } else {
            let x = Tensor::from_slice(&obs).view([1, od as i64]).to_device(opts.device);
            Vec::<f32>::try_from(agent.act(&x, false).to_device(Device::Cpu).flatten(0, -1))
                .expect("f32 action")
        };
        let step = env.step(&act_space.unscale(&buffer_action))?;
        num_timesteps += 1;
        buffer.add(&obs, &step.obs, &buffer_action, step.reward, step.terminated, num_timesteps - 1);
        ep_return += step.reward;
        ep_len += 1;
        progress.step = num_timesteps;
        progress.run_steps = run_step + 1;
        let episode_ended = step.terminated || step.truncated;
        if episode_ended {
            episodes += 1;
            episode_returns.push(ep_return);
            progress.episodes = episodes;
            progress.last_episode_return = Some(ep_return);
            cb.on_episode(&progress, ep_return, ep_len);
            monitor.episode(ep_return, ep_len, started.elapsed().as_secs_f64());
            if recorder.is_active() {
                let _ = recorder.episode(num_timesteps, &EpisodeRecord { ret: ep_return, length: ep_len });
            }
            ep_return = 0.0;
            ep_len = 0;
            obs = env.reset(None)?;
        } else {
            obs = step.obs;
        }

        if num_timesteps % hp.train_freq as u64 == 0
            && num_timesteps > learning_starts
            && buffer.len() >= min_buffer
        {
            for _ in 0..hp.gradient_steps {
                let batch = buffer.sample(hp.batch_size, &mut rng, opts.device);
                progress.last_update = Some(agent.update(&batch));
            }
            progress.updates = agent.n_updates();
            if record_every > 0 && progress.updates / record_every > recorded_block && recorder.is_active() {
                recorded_block = progress.updates / record_every;
                record_state(&mut recorder, agent.as_ref(), &progress, &buffer, &act_space);
            }
        }
        let mut ctx =
            PrototypeContext { buffer: &buffer, step: num_timesteps, episodes, episode_ended, rng: &mut rng };
        let events = agent.manage_prototypes(&mut ctx);
        for event in &events {
            log_event(&events_path, event);
            cb.on_agent_event(event);
            if recorder.is_active() {
                let _ = recorder.prototype_event(num_timesteps, event);
                for c in event.changes() {
                    recorder.source_state(num_timesteps, c.index, c.new_source_step, &c.new_source_state);
                }
            }
        }
        if !events.is_empty() && recorder.is_active() {
            if let Some(p) = one_thread(|| agent.prototype_snapshot(&buffer, &act_space)) {
                let _ = recorder.prototypes(num_timesteps, &p);
            }
        }
        recorder.tick();
        cb.on_step(&progress);

        let checkpoint_due =
            opts.checkpoint_every > 0 && (run_step + 1).is_multiple_of(opts.checkpoint_every as u64);
        let eval_due = evaluator.as_ref().is_some_and(|e| e.due(num_timesteps));
        if checkpoint_due || eval_due {
            let trained = started.elapsed().as_secs_f64() - evaluator.as_ref().map_or(0.0, |e| e.seconds);
            let saved = save(agent.as_ref(), &buffer, num_timesteps, episodes, checkpoint_due, trained)?;
            if let Some(p) = &saved.step_path {
                cb.on_checkpoint(p);
            }
            if let (true, Some(ev)) = (eval_due, evaluator.as_mut()) {
                evaluate_saved(ev, &saved, &mut recorder, cb, started.elapsed().as_secs_f64())?;
            }
            last_save = Some(saved);
        }
    }
    let run_seconds = started.elapsed().as_secs_f64();
    let loop_eval_seconds = evaluator.as_ref().map_or(0.0, |e| e.seconds);
    if recorder.is_active() {
        // The state the final checkpoint holds.
        record_state(&mut recorder, agent.as_ref(), &progress, &buffer, &act_space);
        let _ = recorder.flush();
    }
    // The final model: the checkpoint the last step wrote, or one written now.
    let saved = match last_save {
        Some(s) if s.config.step == num_timesteps && s.step_path.is_some() => s,
        _ => {
            let s = save(
                agent.as_ref(),
                &buffer,
                num_timesteps,
                episodes,
                true,
                run_seconds - loop_eval_seconds,
            )?;
            if let Some(p) = &s.step_path {
                cb.on_checkpoint(p);
            }
            s
        }
    };
    // The final evaluation: the periodic one at this step if it just ran, else one more.
    let eval = match (evaluator.as_mut(), stopped_early) {
        (Some(ev), false) => Some(match ev.at(num_timesteps).cloned() {
            Some(e) => e,
            None => {
                cb.on_eval_start(opts.eval_episodes);
                evaluate_saved(ev, &saved, &mut recorder, cb, run_seconds)?
            }
        }),
        _ => None,
    };
    // MCAP summary and footer, .rrd footer (dropping the recorder on an error path does too).
    let _ = recorder.finish();
    let recordings = recorder.names();
    Ok(TrainSummary {
        checkpoint: latest,
        steps: num_timesteps,
        episodes,
        episode_returns,
        run_seconds,
        steps_per_second: progress.run_steps as f64 / (run_seconds - loop_eval_seconds).max(1e-9),
        eval: eval.map(|e| EvalResult::from_returns(e.returns, e.lengths)),
        wall_seconds: started.elapsed().as_secs_f64(),
        evaluations: evaluator.as_ref().map_or(0, |e| e.count),
        eval_seconds: evaluator.as_ref().map_or(0.0, |e| e.seconds),
        best: evaluator.as_ref().and_then(|e| e.best.clone()),
        stopped_early,
        recordings,
    })
}

/// Evaluation episodes are reset with seeds from `seed + EVAL_SEED_OFFSET` on: apart from the
/// training env's (`seed`), and the same at every evaluation of a run.
pub const EVAL_SEED_OFFSET: u64 = 1_000_000;

/// A checkpoint as [`train`]'s `save` wrote it.
struct Saved {
    tensors: Vec<(String, Tensor)>,
    config: CheckpointConfig,
    step_path: Option<PathBuf>,
}

/// Records the latest update statistics and, for agents with prototypes, a prototype snapshot.
fn record_state(
    recorder: &mut FanOut,
    agent: &dyn Agent,
    progress: &TrainProgress,
    buffer: &ReplayBuffer,
    act_space: &BoxSpace,
) {
    if let Some(s) = &progress.last_update {
        let _ = recorder.update(progress.step, &UpdateRecord::new(progress.updates, s));
    }
    if let Some(p) = one_thread(|| agent.prototype_snapshot(buffer, act_space)) {
        let _ = recorder.prototypes(progress.step, &p);
    }
}

/// Runs recording-only tensor work on one intra-op thread. Those ops are small; split over
/// OpenMP threads on a busy machine, each parallel region can wait a whole scheduler slice for
/// its worker (measured: 4x the training's own CPU time on 2 loaded cores).
fn one_thread<T>(f: impl FnOnce() -> T) -> T {
    let threads = tch::get_num_threads();
    if threads <= 1 {
        return f();
    }
    tch::set_num_threads(1);
    let out = f();
    tch::set_num_threads(threads);
    out
}

/// `monitor.csv` in SB3's `Monitor` layout (`r,l,t`: return, length, seconds since start),
/// appended per episode. Like every log, a failed write warns once and training goes on.
struct Monitor {
    file: Option<std::fs::File>,
}

impl Monitor {
    fn open(path: &Path) -> Self {
        use std::io::Write;
        let fresh = !path.exists();
        let file = std::fs::OpenOptions::new().create(true).append(true).open(path).and_then(|mut f| {
            if fresh {
                writeln!(f, "r,l,t")?;
            }
            Ok(f)
        });
        match file {
            Ok(f) => Self { file: Some(f) },
            Err(e) => {
                eprintln!("warning: not writing {}: {e}", path.display());
                Self { file: None }
            }
        }
    }

    fn episode(&mut self, ret: f64, len: usize, t: f64) {
        use std::io::Write;
        if let Some(f) = &mut self.file {
            if let Err(e) = writeln!(f, "{ret:.6},{len},{t:.3}") {
                eprintln!("warning: stopped writing monitor.csv: {e}");
                self.file = None;
            }
        }
    }
}

/// The config a checkpoint of `agent`, trained with `opts`, carries at `step`.
pub fn checkpoint_config(
    opts: &TrainOptions,
    agent: &dyn Agent,
    obs_space: &BoxSpace,
    act_space: &BoxSpace,
    step: u64,
    episodes: u64,
) -> CheckpointConfig {
    let is_proto = agent.algo() == Algo::ProtoSac;
    CheckpointConfig {
        format_version: FORMAT_VERSION,
        algo: agent.algo(),
        env_id: opts.env_id.clone(),
        observation_space: obs_space.clone(),
        action_space: act_space.clone(),
        architecture: agent.architecture(),
        hyperparams: opts.hyperparams.clone(),
        step,
        updates: agent.n_updates(),
        episodes,
        seed: opts.seed,
        ent_coef: agent.ent_coef(),
        created_by: format!("protosac {}", env!("CARGO_PKG_VERSION")),
        sim_eps: is_proto.then_some(opts.proto.sim_eps),
        protosac: is_proto.then(|| opts.proto.clone()),
        distill: None,
        observation_normalization: "none".into(),
        evaluation: None,
        train_seconds: None,
        train_cpu: None,
    }
}

/// Appends one event to `prototype_events.jsonl`; a failed write warns and training goes on.
fn log_event(path: &Path, event: &AgentEvent) {
    use std::io::Write;
    let line = match serde_json::to_string(event) {
        Ok(l) => l,
        Err(_) => return,
    };
    let result = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .and_then(|mut f| writeln!(f, "{line}"));
    if let Err(e) = result {
        eprintln!("warning: could not log a prototype event to {}: {e}", path.display());
    }
}
