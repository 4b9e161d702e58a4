//! The training loop (SB3 `OffPolicyAlgorithm.learn` / `collect_rollouts` semantics): random
//! actions before `learning_starts`, `gradient_steps` updates every `train_freq` env steps,
//! prototype management, checkpoints, periodic evaluations and recordings through the
//! [`crate::record::Recorder`] interface. What it writes and when: docs/protosac.md ("The
//! training loop"). Options and reports: options.rs; checkpoints: checkpoints.rs;
//! `--resume`: resume.rs; recordings: recording.rs; monitor.csv and the event log: logs.rs.
//! The loop times its phases ([`PhaseTimes`]) for the summary and the benchmarks.

mod checkpoints;
mod logs;
mod options;
mod recording;
mod resume;
mod run_state;

pub use checkpoints::checkpoint_config;
pub use options::{
    PhaseTimes, StateOptions, TrainCallback, TrainOptions, TrainProgress, TrainSummary,
    DEFAULT_MAX_STATE_BYTES, EVAL_SEED_OFFSET,
};
pub use resume::{auto_resume, AutoResume, Finished, FinishedEval};
pub use run_state::{sidecar_path, torch_seed, STATE_SUFFIX};

use super::agent::{Agent, PrototypeContext};
use super::evaluation::Evaluator;
use super::protosac::ProtoSacAgent;
use super::replay_buffer::ReplayBuffer;
use super::sac::SacAgent;
use crate::checkpoint::{Algo, Evaluation};
use crate::envs::{make_env, Env};
use crate::error::{CoreError, Result};
use crate::eval::EvalResult;
use crate::policy::cnn::ImageEncoderSpec;
use crate::record::{EpisodeRecord, FanOut, Recorder};
use checkpoints::{Saved, Saver};
use logs::{log_event, Monitor};
use options::time;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use recording::{one_thread, record_state};
use resume::Start;
use run_state::StateRef;
use std::sync::atomic::Ordering;
use std::time::Instant;
use tch::{Device, Tensor};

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
    // Frames are bytes: a quarter of the memory, as SB3 keeps the space's uint8.
    let pixels = agent.architecture().image_encoder.is_some();
    if opts.state.saves() {
        run_state::check_size(hp.buffer_size, od, ad, pixels, opts.state.max_bytes)?;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0x5ac0_5ac0);
    let cpu = crate::runtime::cpu_model();
    let mut start = match &opts.resume {
        Some(path) => resume::resume(path, opts, agent.as_mut())?,
        None => Start::fresh(),
    };
    let (mut num_timesteps, mut episodes, min_buffer) =
        (start.num_timesteps, start.episodes, start.min_buffer);
    // The step count this run ends at (see StateOptions::total_steps).
    let target_steps = opts
        .state
        .total_steps
        .or(start.state.as_ref().map(|s| s.target_steps))
        .unwrap_or(num_timesteps + opts.steps as u64);
    // A fresh run or an exact resume: the loop behaves as an uninterrupted run's would.
    let exact = opts.resume.is_none() || start.state.is_some();
    // The run is not finished until it reaches its target again.
    let _ = std::fs::remove_file(opts.out_dir.join(crate::explain::sweep::FINISHED_FILE));

    let mut buffer = ReplayBuffer::new(hp.buffer_size, od, ad);
    if pixels {
        buffer = buffer.with_pixel_storage();
    }
    let mut obs = env.reset(Some(opts.seed))?;
    let (mut ep_return, mut ep_len) = (0.0f64, 0usize);
    // Seconds of the run before this process (monitor.csv and evaluations.csv times go on).
    let mut time_offset = 0.0;
    let mut resumed_best = None;
    if let Some(state) = start.state.take() {
        if buffer.has_pixel_storage() != state.buffer.has_pixel_storage() || state.buffer.dims() != (od, ad) {
            return Err(CoreError::Invalid(
                "the sidecar's replay buffer does not fit this env and agent".into(),
            ));
        }
        (rng, buffer, time_offset, resumed_best) = (state.rng, state.buffer, state.wall_seconds, state.best);
        match state.env {
            Some(snapshot) => {
                env.restore(&snapshot)?;
                (obs, ep_return, ep_len) = (state.obs, state.ep_return, state.ep_len);
            }
            None => {
                // An env without a snapshot (Box2D through the bridge): a new episode, seeded from
                // the step, so that the continuation is at least repeatable.
                eprintln!(
                    "note: {} has no snapshot of its state: the episode in progress at step {num_timesteps} \
                     ({ep} steps) is dropped and a new one starts (docs/checkpoint-format.md)",
                    opts.env_id,
                    ep = state.ep_len
                );
                obs = env.reset(Some(opts.seed ^ num_timesteps))?;
            }
        }
        logs::truncate_after(&opts.out_dir, num_timesteps, episodes);
    } else if opts.resume.is_none() {
        logs::truncate_after(&opts.out_dir, 0, 0);
    }

    cb.on_start(opts);
    let saver = Saver::new(opts, &obs_space, &act_space, start.prior_train_seconds, cpu)?;
    let events_path = opts.out_dir.join("prototype_events.jsonl");
    let mut recorder = recording::open(opts, num_timesteps)?;
    let record_every = opts.record.every_updates;
    let mut recorded_block = agent.n_updates().checked_div(record_every).unwrap_or(0);
    let mut evaluator = (opts.eval_episodes > 0).then(|| {
        let seed = opts.seed + EVAL_SEED_OFFSET;
        let mut ev = Evaluator::new(
            &opts.out_dir,
            opts.eval_freq as u64,
            opts.eval_episodes,
            seed,
            opts.resume.is_some(),
        );
        if let Some(best) = &resumed_best {
            ev.best = Some(best.clone());
        }
        ev
    });
    let evaluate_saved = |ev: &mut Evaluator,
                          saved: &Saved,
                          recorder: &mut FanOut,
                          cb: &mut dyn TrainCallback,
                          run_seconds: f64|
     -> Result<Evaluation> {
        let e = ev.evaluate(&saver.latest, &saved.tensors, &saved.config, opts.device, run_seconds)?;
        let _ = recorder.eval(e.step, &e);
        cb.on_evaluation(&e);
        Ok(e)
    };

    let mut progress = TrainProgress {
        step: num_timesteps,
        total_run_steps: target_steps.saturating_sub(num_timesteps),
        episodes,
        updates: agent.n_updates(),
        ..Default::default()
    };
    let mut episode_returns = Vec::new();
    let learning_starts = hp.learning_starts as u64;
    let started = Instant::now();
    let mut monitor = Monitor::open(&opts.out_dir.join("monitor.csv"));
    let mut stopped_early = false;
    // The latest checkpoint written in the loop, so that the end need not write it again, and
    // whether its sidecar was written.
    let mut last_save: Option<(Saved, bool)> = None;
    // Writes the sidecar of checkpoint `$path`: the loop's state as it is now (run_state.rs).
    macro_rules! write_state {
        ($path:expr) => {
            run_state::write(
                &run_state::sidecar_path($path),
                &StateRef {
                    num_timesteps,
                    episodes,
                    target_steps,
                    wall_seconds: time_offset + started.elapsed().as_secs_f64(),
                    rng: &rng,
                    buffer: &buffer,
                    obs: &obs,
                    ep_return,
                    ep_len,
                    env: env.snapshot().ok(),
                    agent: agent.resume_state(),
                    best: evaluator.as_ref().and_then(|e| e.best.clone()),
                },
            )
        };
    }
    if opts.resume.is_some() && recorder.is_active() {
        recording::resumed_prototypes(&mut recorder, agent.as_ref(), &buffer, &act_space, num_timesteps);
    }

    // The update's own threads do the parallel work; this thread's few small ops stay on one.
    let _one_thread = agent.updates_on_own_threads().then(crate::runtime::OneTorchThread::new);
    // Each phase's time: `time(&mut phases.X, || ...)`.
    let mut phases = PhaseTimes::default();
    let mut run_step = 0u64;
    while num_timesteps < target_steps {
        if opts.stop.load(Ordering::Relaxed) {
            stopped_early = true;
            break;
        }
        // Every torch draw of this step (actions, the update's noise, gSDE's matrix) comes
        // from (seed, step), so that a resumed run draws what an uninterrupted one would.
        tch::manual_seed(run_state::torch_seed(opts.seed, num_timesteps));
        let buffer_action: Vec<f32> = time(&mut phases.act, || {
            // gSDE (SB3 `collect_rollouts`): a new noise matrix at each rollout start (a rollout
            // is `train_freq` steps, counted from the run's start) and every `sde_sample_freq`
            // steps within it.
            if hp.use_sde {
                let in_rollout = num_timesteps % hp.train_freq as u64;
                let every = hp.sde_sample_freq;
                if in_rollout == 0 || (every > 0 && in_rollout.is_multiple_of(every as u64)) {
                    agent.reset_noise();
                }
            }
            // SB3 `_sample_action`: random before learning_starts (not after a plain resume).
            if num_timesteps < learning_starts && exact && !(hp.use_sde && hp.use_sde_at_warmup) {
                let a: Vec<f32> = act_space
                    .low
                    .iter()
                    .zip(&act_space.high)
                    .map(|(&lo, &hi)| rng.gen_range(lo..=hi))
                    .collect();
                act_space.scale(&a)
            } else {
                let x = Tensor::from_slice(&obs).view([1, od as i64]).to_device(opts.device);
                Vec::<f32>::try_from(agent.act(&x, false).to_device(Device::Cpu).flatten(0, -1))
                    .expect("f32 action")
            }
        });
        let step = time(&mut phases.env_step, || env.step(&act_space.unscale(&buffer_action)))?;
        num_timesteps += 1;
        time(&mut phases.buffer_add, || {
            buffer.add(&obs, &step.obs, &buffer_action, step.reward, step.terminated, num_timesteps - 1)
        });
        ep_return += step.reward;
        ep_len += 1;
        progress.step = num_timesteps;
        run_step += 1;
        progress.run_steps = run_step;
        let episode_ended = step.terminated || step.truncated;
        if episode_ended {
            episodes += 1;
            episode_returns.push(ep_return);
            progress.episodes = episodes;
            progress.last_episode_return = Some(ep_return);
            cb.on_episode(&progress, ep_return, ep_len);
            monitor.episode(ep_return, ep_len, time_offset + started.elapsed().as_secs_f64());
            if recorder.is_active() {
                let record = EpisodeRecord { ret: ep_return, length: ep_len };
                let _ = time(&mut phases.recording, || recorder.episode(num_timesteps, &record));
            }
            ep_return = 0.0;
            ep_len = 0;
            obs = time(&mut phases.env_step, || env.reset(None))?;
        } else {
            obs = step.obs;
        }

        if num_timesteps % hp.train_freq as u64 == 0
            && num_timesteps > learning_starts
            && buffer.len() >= min_buffer
        {
            for _ in 0..hp.gradient_steps {
                let batch = time(&mut phases.sample, || buffer.sample(hp.batch_size, &mut rng, opts.device));
                progress.last_update = Some(time(&mut phases.update, || agent.update(&batch)));
            }
            progress.updates = agent.n_updates();
            if record_every > 0 && progress.updates / record_every > recorded_block && recorder.is_active() {
                recorded_block = progress.updates / record_every;
                time(&mut phases.recording, || {
                    record_state(&mut recorder, agent.as_ref(), &progress, &buffer, &act_space)
                });
            }
        }
        let events = time(&mut phases.prototypes, || {
            let mut ctx = PrototypeContext {
                buffer: &buffer,
                step: num_timesteps,
                episodes,
                episode_ended,
                rng: &mut rng,
            };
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
            events
        });
        time(&mut phases.recording, || {
            if !events.is_empty() && recorder.is_active() {
                if let Some(p) = one_thread(|| agent.prototype_snapshot(&buffer, &act_space)) {
                    let _ = recorder.prototypes(num_timesteps, &p);
                }
            }
            recorder.tick();
        });
        progress.phases = phases;
        progress.phases.close(started.elapsed().as_secs_f64());
        cb.on_step(&progress);

        let checkpoint_due =
            opts.checkpoint_every > 0 && num_timesteps.is_multiple_of(opts.checkpoint_every as u64);
        let eval_due = evaluator.as_ref().is_some_and(|e| e.due(num_timesteps));
        if checkpoint_due || eval_due {
            let t = Instant::now();
            let trained = started.elapsed().as_secs_f64() - evaluator.as_ref().map_or(0.0, |e| e.seconds);
            let saved =
                saver.save(agent.as_ref(), &buffer, num_timesteps, episodes, checkpoint_due, trained)?;
            if let (true, Some(ev)) = (eval_due, evaluator.as_mut()) {
                evaluate_saved(ev, &saved, &mut recorder, cb, time_offset + started.elapsed().as_secs_f64())?;
            }
            // The sidecar after the evaluation, so that it holds this step's best.
            let mut state_saved = false;
            if let (Some(p), true) = (&saved.step_path, opts.state.every_checkpoint) {
                write_state!(p)?;
                state_saved = true;
            }
            if let Some(p) = &saved.step_path {
                cb.on_checkpoint(p);
            }
            last_save = Some((saved, state_saved));
            phases.checkpoints_eval += t.elapsed().as_secs_f64();
        }
    }
    let run_seconds = started.elapsed().as_secs_f64();
    phases.close(run_seconds);
    let loop_eval_seconds = evaluator.as_ref().map_or(0.0, |e| e.seconds);
    if recorder.is_active() {
        // The state the final checkpoint holds.
        record_state(&mut recorder, agent.as_ref(), &progress, &buffer, &act_space);
        let _ = recorder.flush();
    }
    // The final model: the checkpoint the last step wrote, or one written now.
    let (saved, state_saved, written_now) = match last_save {
        Some((s, state)) if s.config.step == num_timesteps && s.step_path.is_some() => (s, state, false),
        _ => {
            let trained = run_seconds - loop_eval_seconds;
            (saver.save(agent.as_ref(), &buffer, num_timesteps, episodes, true, trained)?, false, true)
        }
    };
    let want_state = opts.state.every_checkpoint || (stopped_early && opts.state.on_stop);
    if let (Some(p), true, false) = (&saved.step_path, want_state, state_saved) {
        write_state!(p)?;
    }
    if let (Some(p), true) = (&saved.step_path, written_now) {
        cb.on_checkpoint(p);
    }
    // The final evaluation: the periodic one at this step if it just ran, else one more.
    let eval = match (evaluator.as_mut(), stopped_early) {
        (Some(ev), false) => Some(match ev.at(num_timesteps).cloned() {
            Some(e) => e,
            None => {
                cb.on_eval_start(opts.eval_episodes);
                evaluate_saved(ev, &saved, &mut recorder, cb, time_offset + run_seconds)?
            }
        }),
        _ => None,
    };
    if !stopped_early {
        let finished = resume::Finished {
            step: num_timesteps,
            target_steps,
            checkpoint: "agent.safetensors".into(),
            eval: eval.as_ref().map(|e| resume::FinishedEval {
                mean: e.mean,
                std: e.std,
                episodes: e.episodes,
            }),
            wall_seconds: time_offset + started.elapsed().as_secs_f64(),
            train_seconds: saved.config.train_seconds,
        };
        resume::write_finished(&opts.out_dir, &finished)?;
    }
    // MCAP summary and footer, .rrd footer (dropping the recorder on an error path does too).
    let _ = recorder.finish();
    let recordings = recorder.names();
    Ok(TrainSummary {
        checkpoint: saver.latest.clone(),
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
        phases,
    })
}
