//! Serving connections: our own accept loop over hyper's HTTP/1 connection driver, so that slow
//! or idle clients cannot hold the server.
//!
//! Why not `axum::serve`: it sets no hyper timer, so hyper's header-read timeout never applies
//! (a client sending one header byte every 2 s held its connection forever), it bounds nothing
//! about connections, and its graceful shutdown waits for every connection, a half-sent request
//! included (SIGTERM then never ended the process). Why not tower layers (`tower::limit`,
//! `tower_http::timeout`): they act once a request has been parsed, and the clients that hurt
//! are the ones that never finish sending one. What this does instead:
//! - hyper's `header_read_timeout` with a `TokioTimer`: a request head must arrive within
//!   [`ConnLimits::header_read_timeout`]; hyper runs the same timer while a keep-alive
//!   connection waits for its next request, so it is also the idle keep-alive timeout;
//! - at most [`ConnLimits::max_connections`] open connections; a new one beyond that (or an
//!   accept that fails for want of file descriptors) closes the oldest connection that is not
//!   running a request (idle, or still sending its head), so a flood of slow sockets cannot keep
//!   `/healthz` out; when every connection is busy, the new one is closed at once;
//! - shutdown: stop accepting, tell every connection to finish its request in flight and close,
//!   and drop whatever is still open after [`ConnLimits::shutdown_grace`].
//!
//! The server speaks HTTP/1.1 only (axum's `http2` feature is off), so hyper's http1 builder is
//! used directly rather than hyper-util's auto builder.

use axum::Router;
use hyper_util::rt::{TokioIo, TokioTimer};
use std::collections::BTreeMap;
use std::future::Future;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::net::TcpListener;
use tokio::sync::{watch, Notify};

/// Default of `--max-connections`.
pub const DEFAULT_MAX_CONNECTIONS: usize = 512;
/// Default of `--header-timeout-secs`: a request head (and the next request on an idle
/// keep-alive connection) must arrive within this.
pub const DEFAULT_HEADER_READ_TIMEOUT: Duration = Duration::from_secs(10);
/// Default of `--shutdown-grace-secs`: how long requests in flight may run after SIGTERM.
pub const DEFAULT_SHUTDOWN_GRACE: Duration = Duration::from_secs(10);
/// The most bytes a request head (request line and headers) may have; beyond it 431 (414 when
/// the request line alone is over it). hyper answers these itself; [`crate::hyper_errors`]
/// gives its answers the JSON error body.
pub const MAX_HEADER_BYTES: usize = 64 << 10;
/// The most header fields a request may have (hyper's default) → 431.
pub const MAX_HEADERS: usize = 100;
/// How long the accept loop waits after an accept error before trying again (EMFILE would
/// otherwise spin).
const ACCEPT_ERROR_BACKOFF: Duration = Duration::from_millis(50);

/// The connection limits of a server (docs/server.md, "Limits and errors").
#[derive(Clone, Debug)]
pub struct ConnLimits {
    pub max_connections: usize,
    pub header_read_timeout: Duration,
    pub shutdown_grace: Duration,
}

impl Default for ConnLimits {
    fn default() -> Self {
        Self {
            max_connections: DEFAULT_MAX_CONNECTIONS,
            header_read_timeout: DEFAULT_HEADER_READ_TIMEOUT,
            shutdown_grace: DEFAULT_SHUTDOWN_GRACE,
        }
    }
}

/// One open connection, as the accept loop sees it.
struct Entry {
    /// Requests of this connection being handled now (0: idle or still sending its head).
    busy: Arc<AtomicUsize>,
    /// Notified to drop the connection at once.
    evict: Arc<Notify>,
}

/// The open connections, oldest first (ids increase).
#[derive(Default)]
struct Tracker {
    open: Mutex<BTreeMap<u64, Entry>>,
}

impl Tracker {
    fn len(&self) -> usize {
        self.open.lock().expect("connection tracker").len()
    }

    /// Closes the oldest connection not running a request; false when all are busy.
    fn evict_oldest_idle(&self) -> bool {
        let mut open = self.open.lock().expect("connection tracker");
        let victim = open.iter().find(|(_, e)| e.busy.load(Ordering::Acquire) == 0).map(|(id, _)| *id);
        match victim.and_then(|id| open.remove(&id)) {
            Some(e) => {
                e.evict.notify_one();
                true
            }
            None => false,
        }
    }

    fn remove(&self, id: u64) {
        self.open.lock().expect("connection tracker").remove(&id);
    }
}

/// Counts a request as running on its connection while it lives.
struct BusyGuard(Arc<AtomicUsize>);

impl BusyGuard {
    fn enter(busy: &Arc<AtomicUsize>) -> Self {
        busy.fetch_add(1, Ordering::AcqRel);
        Self(busy.clone())
    }
}

impl Drop for BusyGuard {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
    }
}

/// Serves `app` on `listener` under `limits` until `shutdown` resolves, then drains within the
/// grace period and returns.
pub async fn serve(
    listener: TcpListener,
    app: Router,
    limits: ConnLimits,
    shutdown: impl Future<Output = ()>,
) -> std::io::Result<()> {
    let tracker = Arc::new(Tracker::default());
    let (stop_tx, stop_rx) = watch::channel(false);
    let mut next_id = 0u64;
    let mut builder = hyper::server::conn::http1::Builder::new();
    builder
        .timer(TokioTimer::new())
        .header_read_timeout(limits.header_read_timeout)
        .max_header_size(MAX_HEADER_BYTES)
        .max_headers(MAX_HEADERS)
        .keep_alive(true);
    let builder = Arc::new(builder);
    tokio::pin!(shutdown);
    loop {
        let (stream, _peer) = tokio::select! {
            _ = &mut shutdown => break,
            accepted = listener.accept() => match accepted {
                Ok(s) => s,
                Err(e) => {
                    // Out of file descriptors (EMFILE/ENFILE) and the like: make room, back off.
                    if !tracker.evict_oldest_idle() {
                        eprintln!("warning: accepting a connection failed: {e}");
                    }
                    tokio::time::sleep(ACCEPT_ERROR_BACKOFF).await;
                    continue;
                }
            },
        };
        if tracker.len() >= limits.max_connections && !tracker.evict_oldest_idle() {
            // Every connection is running a request: refuse this one (closing it).
            drop(stream);
            continue;
        }
        let _ = stream.set_nodelay(true);
        let id = next_id;
        next_id += 1;
        let busy = Arc::new(AtomicUsize::new(0));
        let evict = Arc::new(Notify::new());
        tracker
            .open
            .lock()
            .expect("connection tracker")
            .insert(id, Entry { busy: busy.clone(), evict: evict.clone() });
        let router = app.clone();
        let service = hyper::service::service_fn(move |req: hyper::Request<hyper::body::Incoming>| {
            let guard = BusyGuard::enter(&busy);
            let call = tower::ServiceExt::oneshot(router.clone(), req.map(axum::body::Body::new));
            async move {
                let res = call.await;
                drop(guard);
                res
            }
        });
        let builder = builder.clone();
        let tracker = tracker.clone();
        let mut stop = stop_rx.clone();
        let grace = limits.shutdown_grace;
        tokio::spawn(async move {
            let io = crate::hyper_errors::JsonErrorIo::new(TokioIo::new(stream));
            let conn = builder.serve_connection(io, service);
            tokio::pin!(conn);
            tokio::select! {
                _ = conn.as_mut() => {}
                _ = evict.notified() => {}
                _ = stop.changed() => {
                    conn.as_mut().graceful_shutdown();
                    tokio::select! {
                        _ = conn.as_mut() => {}
                        _ = evict.notified() => {}
                        _ = tokio::time::sleep(grace) => {}
                    }
                }
            }
            tracker.remove(id);
        });
    }
    drop(listener);
    let _ = stop_tx.send(true);
    // Every connection ends within the grace period (each task drops its own at the deadline);
    // this waits a little longer for those tasks to finish.
    let deadline = tokio::time::Instant::now() + limits.shutdown_grace + Duration::from_millis(500);
    while tracker.len() > 0 && tokio::time::Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    Ok(())
}
