//! What the loop sends to the [`Recorder`]: the sinks it opens, update statistics and
//! prototype snapshots. Recording reads the agent only (no random draws), so it leaves
//! training unchanged.

use super::options::{TrainOptions, TrainProgress};
use crate::envs::{make_env, BoxSpace};
use crate::error::Result;
use crate::record::{self, FanOut, Recorder, RunInfo, UpdateRecord};
use crate::train::agent::Agent;
use crate::train::replay_buffer::ReplayBuffer;

/// The recordings `opts.record` asks for, in `opts.out_dir`; source-state images come from a
/// second instance of the env's renderer.
pub(super) fn open(opts: &TrainOptions, start_step: u64) -> Result<FanOut> {
    let run = RunInfo { env_id: opts.env_id.clone(), algo: opts.algo, seed: opts.seed, start_step };
    let mut recorder = record::open(&opts.record, &opts.out_dir, &run);
    if recorder.is_active() {
        let renderer = make_env(&opts.env_id)?;
        recorder.render_sources_with(Box::new(move |s| renderer.render_obs(s).ok().map(|i| i.to_png())));
    }
    Ok(recorder)
}

/// A resumed agent already has its prototypes: records them and their source images.
pub(super) fn resumed_prototypes(
    recorder: &mut FanOut,
    agent: &dyn Agent,
    buffer: &ReplayBuffer,
    act_space: &BoxSpace,
    step: u64,
) {
    if let Some(p) = one_thread(|| agent.prototype_snapshot(buffer, act_space)) {
        for (i, state) in p.source_states.iter().enumerate() {
            if let Some(state) = state {
                recorder.source_state(step, i, p.source_steps[i].unwrap_or(0), state);
            }
        }
        let _ = recorder.prototypes(step, &p);
    }
}

/// Records the latest update statistics and, for agents with prototypes, a prototype snapshot.
pub(super) fn record_state(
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
/// its worker (the measurement: docs/training-speed.md, "Recording work on one thread").
pub(super) fn one_thread<T>(f: impl FnOnce() -> T) -> T {
    let _one = crate::runtime::OneTorchThread::new();
    f()
}
