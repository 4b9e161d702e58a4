//! The bounded pool for CPU-heavy request work (fidelity, batch explain, `state.png`, pruning
//! sweeps; any route whose work takes more than a fraction of a millisecond).
//!
//! Why: the async workers must stay free for cheap routes (`/healthz`, `/explain`), and the CPU
//! a client can make the server spend must be bounded. What it does:
//! - a job runs on a blocking thread (`spawn_blocking`), at most `workers` at once
//!   (`--heavy-workers`, default: one per core); at most `queue` more wait (`--heavy-queue`);
//!   beyond that [`Heavy::run`] refuses at once with 429 and `Retry-After` (never waits);
//! - identical requests in flight share one computation: [`Heavy::run`] with the same key
//!   (kind, model id, model version, parameters) while a job with that key is queued or running
//!   joins it and gets the same result;
//! - a job is cancelled when every request waiting on it has gone (a client disconnect, the
//!   60 s timeout layer dropping the future): each waiter holds a guard whose drop, for the last
//!   one, sets the job's cancellation flag, which the work checks between episodes and states
//!   (`inspector_explain::fidelity::fidelity_cancellable`, `pruning::pruning_sweep`); a job not
//!   yet started is skipped;
//! - large answers (a batch explain's megabytes) reserve their bytes from a budget of answer
//!   bytes in flight ([`Heavy::reserve_answer`], [`DEFAULT_ANSWER_BUDGET_BYTES`]) and hold the
//!   reservation until the answer has been written out ([`HeldBody`]); beyond it 429, so many
//!   slow clients cannot make the server hold many big answers at once;
//! - counters per kind for `/metrics`.
//!
//! Use from a handler (the closure runs on a blocking thread and gets the cancellation flag):
//! ```ignore
//! let key = format!("{}|{}|{episodes}|{seed}", l.id, l.version);
//! let report: Arc<Report> = state.heavy.run("fidelity", Some(key), move |cancel| compute(&model, cancel)).await?;
//! ```

use crate::error::{ApiError, ApiResult};
use axum::body::Bytes;
use std::any::Any;
use std::collections::{BTreeMap, HashMap};
use std::fmt::Write;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use tokio::sync::{watch, OwnedSemaphorePermit, Semaphore};

/// Default of `--heavy-queue`: jobs that may wait for a worker.
pub const DEFAULT_QUEUE: usize = 32;
/// The `Retry-After` (seconds) of a 429: about one heavy job's time at the defaults.
pub const RETRY_AFTER_SECS: u64 = 2;
/// Answer bytes that reserved answers may hold at once (written out or waiting to be).
pub const DEFAULT_ANSWER_BUDGET_BYTES: usize = 32 << 20;
/// The budget's unit: reservations are rounded up to whole KiB.
const BUDGET_UNIT: usize = 1 << 10;
/// A held answer is handed to hyper in slices of this size, so hyper asks for the next one only
/// once it has room to write it, and the reservation lives until the answer is nearly sent.
const HELD_CHUNK_BYTES: usize = 64 << 10;

/// The bounds of heavy work (options of `protosac-serve`).
#[derive(Clone, Debug)]
pub struct HeavyLimits {
    /// Jobs running at once (`--heavy-workers`).
    pub workers: usize,
    /// Jobs waiting for a worker beyond those (`--heavy-queue`).
    pub queue: usize,
    /// The most states one batch explain may hold (`--max-batch-states`; more: 413).
    pub max_batch_states: usize,
    /// Answer bytes reserved answers may hold at once ([`Heavy::reserve_answer`]).
    pub answer_budget_bytes: usize,
}

impl Default for HeavyLimits {
    fn default() -> Self {
        Self {
            workers: default_workers(),
            queue: DEFAULT_QUEUE,
            max_batch_states: crate::MAX_BATCH,
            answer_budget_bytes: DEFAULT_ANSWER_BUDGET_BYTES,
        }
    }
}

/// Default of `--heavy-workers`: one per core.
pub fn default_workers() -> usize {
    std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
}

/// What a finished job hands its waiters: its value (type-erased, so one map holds every kind)
/// or its error; `None` inside the channel while it runs.
type Outcome = Result<Arc<dyn Any + Send + Sync>, ApiError>;

/// A job in flight, as the map of in-flight jobs holds it.
struct Flight {
    id: u64,
    /// Requests waiting on it; the last to leave cancels it.
    waiters: usize,
    cancel: Arc<AtomicBool>,
    result: watch::Receiver<Option<Outcome>>,
}

/// Counters of one kind of job.
#[derive(Default)]
struct KindStats {
    started: AtomicU64,
    joined: AtomicU64,
    rejected: AtomicU64,
    cancelled: AtomicU64,
    finished: AtomicU64,
}

#[derive(Default)]
struct InFlight {
    /// By key (unkeyed jobs get a key of their own that no request can name).
    flights: HashMap<String, Flight>,
    /// Jobs admitted and not yet ended (running or queued; a cancelled job counts until its
    /// work has stopped, since it holds a worker until then).
    admitted: usize,
}

/// The pool, shared by the handlers ([`crate::AppState::heavy`]).
pub struct Heavy {
    pub limits: HeavyLimits,
    workers: Arc<Semaphore>,
    /// The answer budget, in [`BUDGET_UNIT`]s.
    answers: Arc<Semaphore>,
    inflight: Mutex<InFlight>,
    next_id: AtomicU64,
    running: AtomicUsize,
    queued: AtomicUsize,
    stats: Mutex<BTreeMap<&'static str, Arc<KindStats>>>,
}

impl Heavy {
    pub fn new(limits: HeavyLimits) -> Arc<Self> {
        let limits = HeavyLimits { workers: limits.workers.max(1), ..limits };
        Arc::new(Self {
            workers: Arc::new(Semaphore::new(limits.workers)),
            answers: Arc::new(Semaphore::new(limits.answer_budget_bytes.div_ceil(BUDGET_UNIT))),
            limits,
            inflight: Mutex::default(),
            next_id: AtomicU64::new(1),
            running: AtomicUsize::new(0),
            queued: AtomicUsize::new(0),
            stats: Mutex::default(),
        })
    }

    fn stats(&self, kind: &'static str) -> Arc<KindStats> {
        self.stats.lock().expect("heavy stats").entry(kind).or_default().clone()
    }

    /// Runs `work` on the pool and waits for its result; with `key`, joins a job in flight
    /// with the same key instead of starting another. 429 when the pool and its queue are full.
    /// `work` gets the job's cancellation flag: it should return soon after it is set (its
    /// result is then dropped). Dropping the returned future leaves the job; the last waiter to
    /// leave cancels it.
    pub async fn run<T, F>(
        self: &Arc<Self>,
        kind: &'static str,
        key: Option<String>,
        work: F,
    ) -> ApiResult<Arc<T>>
    where
        T: Send + Sync + 'static,
        F: FnOnce(&AtomicBool) -> ApiResult<T> + Send + 'static,
    {
        let stats = self.stats(kind);
        let (key, id, mut result) = {
            let mut inflight = self.inflight.lock().expect("heavy lock");
            let joined = key.as_ref().and_then(|k| inflight.flights.get_mut(k)).map(|f| {
                f.waiters += 1;
                (f.id, f.result.clone())
            });
            match joined {
                Some((id, result)) => {
                    stats.joined.fetch_add(1, Ordering::Relaxed);
                    (key.expect("joined by key"), id, result)
                }
                None => {
                    if inflight.admitted >= self.limits.workers + self.limits.queue {
                        stats.rejected.fetch_add(1, Ordering::Relaxed);
                        return Err(ApiError::TooManyRequests(format!(
                            "the server is busy: {} heavy jobs are running or queued (--heavy-workers {}, \
                             --heavy-queue {}); retry after {RETRY_AFTER_SECS} s",
                            inflight.admitted, self.limits.workers, self.limits.queue
                        )));
                    }
                    inflight.admitted += 1;
                    stats.started.fetch_add(1, Ordering::Relaxed);
                    let id = self.next_id.fetch_add(1, Ordering::Relaxed);
                    // A NUL never reaches a key from a request: unkeyed jobs are never joined.
                    let key = key.unwrap_or_else(|| format!("\0{id}"));
                    let (tx, rx) = watch::channel(None);
                    let cancel = Arc::new(AtomicBool::new(false));
                    inflight.flights.insert(
                        key.clone(),
                        Flight { id, waiters: 1, cancel: cancel.clone(), result: rx.clone() },
                    );
                    self.spawn(key.clone(), id, stats.clone(), cancel, tx, work);
                    (key, id, rx)
                }
            }
        };
        let _waiting = Waiter { heavy: self.clone(), key, id };
        let outcome = match result.wait_for(Option::is_some).await {
            Ok(v) => v.clone().expect("waited for Some"),
            Err(_) => Err(ApiError::Internal("a heavy job ended without a result".into())),
        };
        outcome?
            .downcast::<T>()
            .map_err(|_| ApiError::Internal(format!("heavy job `{kind}`: one key used for two result types")))
    }

    /// Starts the task that waits for a worker and runs `work` on a blocking thread.
    fn spawn<T, F>(
        self: &Arc<Self>,
        key: String,
        id: u64,
        stats: Arc<KindStats>,
        cancel: Arc<AtomicBool>,
        tx: watch::Sender<Option<Outcome>>,
        work: F,
    ) where
        T: Send + Sync + 'static,
        F: FnOnce(&AtomicBool) -> ApiResult<T> + Send + 'static,
    {
        let this = self.clone();
        tokio::spawn(async move {
            this.queued.fetch_add(1, Ordering::Relaxed);
            let permit = this.workers.clone().acquire_owned().await;
            this.queued.fetch_sub(1, Ordering::Relaxed);
            // `None`: cancelled (skipped before it started, or stopped by the flag).
            let outcome: Option<Outcome> = if permit.is_err() || cancel.load(Ordering::Acquire) {
                None
            } else {
                this.running.fetch_add(1, Ordering::Relaxed);
                let flag = cancel.clone();
                let done = tokio::task::spawn_blocking(move || work(&flag)).await;
                this.running.fetch_sub(1, Ordering::Relaxed);
                match done {
                    Ok(Ok(v)) => Some(Ok(Arc::new(v) as Arc<dyn Any + Send + Sync>)),
                    Ok(Err(_)) if cancel.load(Ordering::Acquire) => None,
                    Ok(Err(e)) => Some(Err(e)),
                    Err(e) => Some(Err(ApiError::Internal(format!("a heavy job crashed: {e}")))),
                }
            };
            drop(permit);
            {
                let mut inflight = this.inflight.lock().expect("heavy lock");
                inflight.admitted -= 1;
                if inflight.flights.get(&key).is_some_and(|f| f.id == id) {
                    inflight.flights.remove(&key);
                }
            }
            let outcome = match outcome {
                Some(o) => {
                    stats.finished.fetch_add(1, Ordering::Relaxed);
                    o
                }
                None => {
                    stats.cancelled.fetch_add(1, Ordering::Relaxed);
                    Err(ApiError::Internal("the job was cancelled".into()))
                }
            };
            let _ = tx.send(Some(outcome));
        });
    }

    /// Whether an answer of about `bytes` could be reserved now (a look before computing it).
    pub fn answer_room(&self, bytes: usize) -> bool {
        self.answers.available_permits() >= bytes.div_ceil(BUDGET_UNIT)
    }

    /// Reserves `bytes` of the answer budget for `body`, or 429 when the answers in flight hold
    /// it: the reservation ends when the returned body is dropped (written out, or the client
    /// gone).
    pub fn reserve_answer(&self, kind: &'static str, body: Bytes) -> ApiResult<HeldBody> {
        let units = body.len().div_ceil(BUDGET_UNIT).max(1);
        let permit = u32::try_from(units)
            .ok()
            .and_then(|n| self.answers.clone().try_acquire_many_owned(n).ok())
            .ok_or_else(|| self.answer_busy(kind, body.len()))?;
        Ok(HeldBody { rest: body, _permit: permit })
    }

    /// The 429 of a full answer budget, counted as a refusal of `kind`.
    pub fn answer_busy(&self, kind: &'static str, bytes: usize) -> ApiError {
        self.stats(kind).rejected.fetch_add(1, Ordering::Relaxed);
        ApiError::TooManyRequests(format!(
            "the server is busy: answers in flight hold its budget of {} MiB; this one is {:.1} MiB; \
             retry after {RETRY_AFTER_SECS} s",
            self.limits.answer_budget_bytes >> 20,
            bytes as f64 / (1 << 20) as f64
        ))
    }

    /// A worker of the pool, for work that manages its own lifetime (a pruning job): waits
    /// for one, however long the queue.
    pub async fn worker(&self) -> Option<OwnedSemaphorePermit> {
        self.workers.clone().acquire_owned().await.ok()
    }
}

impl crate::metrics::Source for Heavy {
    /// The pool's metrics in the Prometheus text format.
    fn render(&self, out: &mut String) {
        let stats: Vec<(&'static str, Arc<KindStats>)> =
            self.stats.lock().expect("heavy stats").iter().map(|(k, v)| (*k, v.clone())).collect();
        type Counter = fn(&KindStats) -> &AtomicU64;
        let counters: [(&str, &str, Counter); 5] = [
            (
                "started",
                "Heavy computations started (requests that joined one in flight are not counted).",
                |s| &s.started,
            ),
            (
                "joined",
                "Requests that joined an identical computation in flight instead of starting one.",
                |s| &s.joined,
            ),
            ("rejected", "Requests refused with 429: the pool and its queue were full.", |s| &s.rejected),
            ("cancelled", "Computations cancelled because every request waiting on them went away.", |s| {
                &s.cancelled
            }),
            ("finished", "Computations that ran to their end (with a result or an error).", |s| &s.finished),
        ];
        for (name, help, get) in counters {
            let _ = writeln!(out, "# HELP protosac_heavy_jobs_{name}_total {help}");
            let _ = writeln!(out, "# TYPE protosac_heavy_jobs_{name}_total counter");
            for (kind, s) in &stats {
                let _ = writeln!(
                    out,
                    "protosac_heavy_jobs_{name}_total{{kind=\"{kind}\"}} {}",
                    get(s).load(Ordering::Relaxed)
                );
            }
        }
        for (name, help, v) in [
            ("running", "Heavy computations running now.", self.running.load(Ordering::Relaxed)),
            ("queued", "Heavy computations waiting for a worker.", self.queued.load(Ordering::Relaxed)),
        ] {
            let _ = writeln!(out, "# HELP protosac_heavy_jobs_{name} {help}");
            let _ = writeln!(out, "# TYPE protosac_heavy_jobs_{name} gauge");
            let _ = writeln!(out, "protosac_heavy_jobs_{name} {v}");
        }
        let _ = writeln!(out, "# HELP protosac_heavy_workers The pool's workers (--heavy-workers).");
        let _ = writeln!(out, "# TYPE protosac_heavy_workers gauge");
        let _ = writeln!(out, "protosac_heavy_workers {}", self.limits.workers);
    }
}

/// An answer body holding its reservation of the answer budget until it is dropped; it hands
/// out its bytes in [`HELD_CHUNK_BYTES`] slices (no copies).
pub struct HeldBody {
    rest: Bytes,
    _permit: OwnedSemaphorePermit,
}

impl http_body::Body for HeldBody {
    type Data = Bytes;
    type Error = std::convert::Infallible;

    fn poll_frame(
        mut self: std::pin::Pin<&mut Self>,
        _cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Option<Result<http_body::Frame<Bytes>, Self::Error>>> {
        if self.rest.is_empty() {
            return std::task::Poll::Ready(None);
        }
        let n = self.rest.len().min(HELD_CHUNK_BYTES);
        let chunk = self.rest.split_to(n);
        std::task::Poll::Ready(Some(Ok(http_body::Frame::data(chunk))))
    }

    fn is_end_stream(&self) -> bool {
        self.rest.is_empty()
    }

    fn size_hint(&self) -> http_body::SizeHint {
        http_body::SizeHint::with_exact(self.rest.len() as u64)
    }
}

/// One request waiting on a job; the last one to leave before the job ends cancels it.
struct Waiter {
    heavy: Arc<Heavy>,
    key: String,
    id: u64,
}

impl Drop for Waiter {
    fn drop(&mut self) {
        let mut inflight = self.heavy.inflight.lock().expect("heavy lock");
        // Gone from the map (or replaced by a newer job): it already ended.
        let Some(f) = inflight.flights.get_mut(&self.key).filter(|f| f.id == self.id) else { return };
        f.waiters -= 1;
        if f.waiters == 0 {
            f.cancel.store(true, Ordering::Release);
            // A request arriving now starts afresh rather than joining a job being cancelled.
            inflight.flights.remove(&self.key);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn pool(workers: usize, queue: usize) -> Arc<Heavy> {
        Heavy::new(HeavyLimits { workers, queue, ..Default::default() })
    }

    /// Work that spins until `release` is set or it is cancelled; counts how often it ran.
    fn blocking(
        release: Arc<AtomicBool>,
        runs: Arc<AtomicUsize>,
    ) -> impl FnOnce(&AtomicBool) -> ApiResult<u32> {
        move |cancel| {
            runs.fetch_add(1, Ordering::SeqCst);
            while !release.load(Ordering::SeqCst) {
                if cancel.load(Ordering::SeqCst) {
                    return Err(ApiError::bad("cancelled"));
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            Ok(7)
        }
    }

    async fn until(f: impl Fn() -> bool) {
        while !f() {
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn identical_requests_share_one_job() {
        let h = pool(1, 0);
        let (release, runs) = (Arc::new(AtomicBool::new(false)), Arc::new(AtomicUsize::new(0)));
        let a = tokio::spawn({
            let (h, w) = (h.clone(), blocking(release.clone(), runs.clone()));
            async move { h.run("t", Some("k".into()), w).await }
        });
        until(|| runs.load(Ordering::SeqCst) == 1).await;
        // The pool is full (1 worker, no queue), yet the same key joins rather than 429.
        let b = tokio::spawn({
            let (h, w) = (h.clone(), blocking(release.clone(), runs.clone()));
            async move { h.run("t", Some("k".into()), w).await }
        });
        let other = h.run("t", Some("other".into()), blocking(release.clone(), runs.clone())).await;
        assert_eq!(other.unwrap_err().status(), axum::http::StatusCode::TOO_MANY_REQUESTS);
        until(|| h.stats("t").joined.load(Ordering::SeqCst) == 1).await;
        release.store(true, Ordering::SeqCst);
        assert_eq!(*a.await.unwrap().unwrap(), 7);
        assert_eq!(*b.await.unwrap().unwrap(), 7);
        assert_eq!(runs.load(Ordering::SeqCst), 1);
    }

    #[test]
    fn held_answers_stay_within_the_budget_until_dropped() {
        let h = Heavy::new(HeavyLimits { answer_budget_bytes: 3 << 20, ..Default::default() });
        let mib = |n: usize| Bytes::from(vec![7u8; n << 20]);
        let a = h.reserve_answer("t", mib(2)).unwrap();
        assert!(!h.answer_room(2 << 20));
        let busy = h.reserve_answer("t", mib(2)).err().unwrap();
        assert_eq!(busy.status(), axum::http::StatusCode::TOO_MANY_REQUESTS);
        let small = h.reserve_answer("t", mib(1)).unwrap();
        drop(a);
        assert!(h.answer_room(2 << 20));
        drop(small);
        // The body hands out every byte, in slices, and then ends.
        let mut body = h.reserve_answer("t", mib(3)).unwrap();
        let (mut n, waker) = (0, std::task::Waker::noop());
        let mut cx = std::task::Context::from_waker(waker);
        use http_body::Body;
        while let std::task::Poll::Ready(Some(Ok(frame))) = std::pin::Pin::new(&mut body).poll_frame(&mut cx)
        {
            let chunk = frame.into_data().unwrap();
            assert!(chunk.len() <= HELD_CHUNK_BYTES && chunk.iter().all(|&b| b == 7));
            n += chunk.len();
        }
        assert_eq!(n, 3 << 20);
        assert!(body.is_end_stream() && !h.answer_room(1));
        drop(body);
        assert!(h.answer_room(3 << 20));
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_job_is_cancelled_only_when_its_last_waiter_leaves() {
        let h = pool(1, 1);
        let (release, runs) = (Arc::new(AtomicBool::new(false)), Arc::new(AtomicUsize::new(0)));
        let start = |h: &Arc<Heavy>| {
            let (h, w) = (h.clone(), blocking(release.clone(), runs.clone()));
            tokio::spawn(async move { h.run("t", Some("k".into()), w).await })
        };
        let a = start(&h);
        until(|| runs.load(Ordering::SeqCst) == 1).await;
        let b = start(&h);
        until(|| h.stats("t").joined.load(Ordering::SeqCst) == 1).await;
        a.abort();
        let _ = a.await;
        tokio::time::sleep(Duration::from_millis(20)).await;
        assert_eq!(h.stats("t").cancelled.load(Ordering::SeqCst), 0, "b still waits");
        b.abort();
        let _ = b.await;
        until(|| h.stats("t").cancelled.load(Ordering::SeqCst) == 1).await;
        // The worker is free again and admission counts nothing left over.
        assert_eq!(h.inflight.lock().unwrap().admitted, 0);
        release.store(true, Ordering::SeqCst);
        let again = h.run("t", Some("k".into()), blocking(release.clone(), runs.clone())).await;
        assert_eq!(*again.unwrap(), 7);
    }
}
