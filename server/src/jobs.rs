//! Background jobs: pruning sweeps, which take seconds. A job runs on a blocking thread, at most
//! `MAX_RUNNING` at a time and only with a worker of the heavy pool ([`crate::heavy`]), so the
//! sweeps and the heavy requests together never run more than `--heavy-workers` computations;
//! its progress and result are kept in memory, and results are cached per (model, model
//! version, parameters): asking again returns the same job. `DELETE /api/jobs/{id}` cancels a
//! job ([`Jobs::cancel`]): at once when it is queued, at its next k when it runs. Results of
//! model versions no longer served are dropped ([`Jobs::purge`]).

use crate::heavy::Heavy;
use crate::registry::Registry;
use inspector_explain::pruning::{pruning_sweep, PruningSweep};
use inspector_explain::Model;
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use tokio::sync::Semaphore;

/// Sweeps that run at once (each already uses every core).
pub const MAX_RUNNING: usize = 1;
/// Jobs that may wait or run at once; more get 429.
pub const MAX_PENDING: usize = 16;
/// Finished jobs kept; the oldest are forgotten beyond this.
pub const MAX_KEPT: usize = 256;

/// What a pruning job computes.
#[derive(Clone, Debug, PartialEq, Eq, Hash, Serialize)]
pub struct PruningParams {
    pub episodes: usize,
    pub seed: u64,
    pub ks: Option<Vec<usize>>,
}

#[derive(Clone, Debug, Serialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum JobState {
    Queued,
    Running,
    Done {
        result: Arc<PruningSweep>,
    },
    Failed {
        error: String,
    },
    /// By `DELETE /api/jobs/{id}` or at shutdown; a running sweep stops at its next k.
    Cancelled,
}

pub struct Job {
    pub id: u64,
    pub model: String,
    pub model_version: u64,
    pub params: PruningParams,
    state: Mutex<JobState>,
    done: AtomicUsize,
    total: AtomicUsize,
    /// Set to stop the sweep at its next k.
    cancel: Arc<AtomicBool>,
}

/// A job as `GET /api/jobs/{id}` shows it.
#[derive(Serialize)]
pub struct JobView {
    pub id: u64,
    pub kind: &'static str,
    pub model: String,
    pub model_version: u64,
    pub params: PruningParams,
    pub progress: Progress,
    #[serde(flatten)]
    pub state: JobState,
}

#[derive(Serialize)]
pub struct Progress {
    pub done: usize,
    pub total: usize,
}

impl Job {
    pub fn view(&self) -> JobView {
        JobView {
            id: self.id,
            kind: "pruning",
            model: self.model.clone(),
            model_version: self.model_version,
            params: self.params.clone(),
            progress: Progress {
                done: self.done.load(Ordering::Relaxed),
                total: self.total.load(Ordering::Relaxed),
            },
            state: self.state.lock().expect("job lock").clone(),
        }
    }

    /// Sets the state, unless the job was cancelled (a sweep stopping after a cancel must not
    /// turn the job back into `failed`, or a late result into `done`).
    fn set(&self, s: JobState) {
        let mut state = self.state.lock().expect("job lock");
        if !matches!(*state, JobState::Cancelled) {
            *state = s;
        }
    }

    pub fn result(&self) -> Option<Arc<PruningSweep>> {
        match &*self.state.lock().expect("job lock") {
            JobState::Done { result } => Some(result.clone()),
            _ => None,
        }
    }

    pub fn finished(&self) -> bool {
        matches!(
            &*self.state.lock().expect("job lock"),
            JobState::Done { .. } | JobState::Failed { .. } | JobState::Cancelled
        )
    }

    /// Failed or cancelled: asking for the same sweep again starts a new job.
    fn failed(&self) -> bool {
        matches!(&*self.state.lock().expect("job lock"), JobState::Failed { .. } | JobState::Cancelled)
    }

    /// Marks the job cancelled and tells its sweep to stop; false when it had already ended.
    fn cancel(&self) -> bool {
        let mut state = self.state.lock().expect("job lock");
        if matches!(*state, JobState::Done { .. } | JobState::Failed { .. } | JobState::Cancelled) {
            return false;
        }
        *state = JobState::Cancelled;
        self.cancel.store(true, Ordering::Release);
        true
    }
}

type CacheKey = (String, u64, PruningParams);

pub struct Jobs {
    next: AtomicU64,
    jobs: Mutex<BTreeMap<u64, Arc<Job>>>,
    by_params: Mutex<HashMap<CacheKey, u64>>,
    /// The latest finished sweep per (model, version), for `pruning.svg`.
    latest: Mutex<HashMap<(String, u64), Arc<PruningSweep>>>,
    running: Arc<Semaphore>,
    /// Set at shutdown ([`Jobs::shutdown`]): no job starts after it.
    shutting_down: AtomicBool,
}

/// Why a job could not be submitted.
pub enum SubmitError {
    Busy,
}

impl Default for Jobs {
    fn default() -> Self {
        Self::new()
    }
}

impl Jobs {
    pub fn new() -> Self {
        Self {
            next: AtomicU64::new(1),
            jobs: Mutex::default(),
            by_params: Mutex::default(),
            latest: Mutex::default(),
            running: Arc::new(Semaphore::new(MAX_RUNNING)),
            shutting_down: AtomicBool::new(false),
        }
    }

    /// `DELETE /api/jobs/{id}`: `None` for an unknown job, else the job and whether this
    /// cancelled it (false: it had already ended).
    pub fn cancel(&self, id: u64) -> Option<(Arc<Job>, bool)> {
        let job = self.get(id)?;
        let cancelled = job.cancel();
        Some((job, cancelled))
    }

    /// At shutdown: cancels every queued or running job (a running sweep stops at its next k).
    pub fn shutdown(&self) {
        self.shutting_down.store(true, Ordering::Release);
        let jobs: Vec<Arc<Job>> = self.jobs.lock().expect("jobs lock").values().cloned().collect();
        for j in jobs {
            j.cancel();
        }
    }

    /// Drops the cached results and the same-parameters lookup of model versions `registry` no
    /// longer serves (the job records stay, up to `MAX_KEPT`, for `GET /api/jobs/{id}`).
    pub fn purge(&self, registry: &Registry) {
        use crate::caches::is_current;
        self.latest.lock().expect("jobs lock").retain(|(id, v), _| is_current(registry, id, *v));
        self.by_params.lock().expect("jobs lock").retain(|(id, v, _), _| is_current(registry, id, *v));
    }

    pub fn get(&self, id: u64) -> Option<Arc<Job>> {
        self.jobs.lock().expect("jobs lock").get(&id).cloned()
    }

    pub fn latest(&self, model: &str, version: u64) -> Option<Arc<PruningSweep>> {
        self.latest.lock().expect("jobs lock").get(&(model.to_string(), version)).cloned()
    }

    /// Starts (or finds) the sweep of `model` with `params`.
    pub fn submit(
        self: &Arc<Self>,
        heavy: &Arc<Heavy>,
        registry: &Registry,
        model_id: &str,
        version: u64,
        model: Arc<Model>,
        params: PruningParams,
    ) -> Result<Arc<Job>, SubmitError> {
        self.purge(registry);
        let key = (model_id.to_string(), version, params.clone());
        if let Some(job) = self.by_params.lock().expect("jobs lock").get(&key).and_then(|id| self.get(*id)) {
            if !job.failed() {
                return Ok(job);
            }
        }
        let mut jobs = self.jobs.lock().expect("jobs lock");
        if jobs.values().filter(|j| !j.finished()).count() >= MAX_PENDING {
            return Err(SubmitError::Busy);
        }
        while jobs.len() >= MAX_KEPT {
            let Some(oldest) = jobs.iter().find(|(_, j)| j.finished()).map(|(id, _)| *id) else { break };
            jobs.remove(&oldest);
        }
        let id = self.next.fetch_add(1, Ordering::Relaxed);
        let job = Arc::new(Job {
            id,
            model: model_id.to_string(),
            model_version: version,
            params: params.clone(),
            state: Mutex::new(JobState::Queued),
            done: AtomicUsize::new(0),
            total: AtomicUsize::new(params.ks.as_ref().map(|k| k.len()).unwrap_or(model.n_prototypes())),
            cancel: Arc::default(),
        });
        jobs.insert(id, job.clone());
        drop(jobs);
        self.by_params.lock().expect("jobs lock").insert(key, id);
        let (this, heavy) = (self.clone(), heavy.clone());
        let j = job.clone();
        tokio::spawn(async move {
            let Ok(_permit) = this.running.clone().acquire_owned().await else { return };
            let Some(_worker) = heavy.worker().await else { return };
            if this.shutting_down.load(Ordering::Acquire) {
                j.cancel();
            }
            // Cancelled while queued: never started.
            if j.cancel.load(Ordering::Acquire) {
                return;
            }
            j.set(JobState::Running);
            let (jb, cancel) = (j.clone(), j.cancel.clone());
            let outcome = tokio::task::spawn_blocking(move || {
                let progress = |done: usize, total: usize| {
                    jb.done.store(done, Ordering::Relaxed);
                    jb.total.store(total, Ordering::Relaxed);
                };
                pruning_sweep(
                    &model,
                    jb.params.episodes,
                    jb.params.seed,
                    jb.params.ks.as_deref(),
                    &progress,
                    &cancel,
                )
            })
            .await;
            match outcome {
                Ok(Ok(sweep)) => {
                    let sweep = Arc::new(sweep);
                    this.latest
                        .lock()
                        .expect("jobs lock")
                        .insert((j.model.clone(), j.model_version), sweep.clone());
                    j.set(JobState::Done { result: sweep });
                }
                Ok(Err(e)) => j.set(JobState::Failed { error: e.to_string() }),
                Err(e) => j.set(JobState::Failed { error: format!("the sweep crashed: {e}") }),
            }
        });
        Ok(job)
    }
}
