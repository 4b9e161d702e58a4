//! `protosac-bench soak`: the explanation server under minutes of mixed load (issue 19's soak).
//!
//! Starts the real `protosac-serve` (as `protosac-bench serve` does, `serve.rs`) on copies of a
//! few checkpoints, then for `--minutes` drives it from client threads of their own, each with
//! one keep-alive connection: `/explain`, batch explain, fidelity (new seeds and repeated ones),
//! pruning jobs polled to their end (some cancelled with `DELETE /api/jobs/{id}`), `state.png`,
//! `/healthz`, `/readyz` and `/metrics`, while one thread rewrites a served checkpoint every
//! `--reload-secs` (a temporary file renamed over it, as the trainer writes) so the server
//! reloads it under load. The server's RSS (`/proc/PID/status` VmRSS) and open descriptors are
//! sampled at the start, every `--sample-secs` and at the end.
//!
//! It prints statuses and p50/p99 per route and fails (non-zero exit) on RSS growth beyond
//! `--max-rss-growth` over the baseline (the RSS once the warm-up is over, see [`baseline`]),
//! any 5xx, a request that got no answer, a server that died, or "panicked" in its stderr.
//! 429s (the heavy-work queue full) are expected under this load: counted, honoured
//! (`Retry-After`), never failures.

use crate::serve::{self, Server};
use anyhow::{Context, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(clap::Args)]
pub struct SoakArgs {
    /// Minutes of load.
    #[arg(long, default_value_t = 10.0)]
    minutes: f64,
    /// Checkpoints to serve, copied round-robin until --copies models are loaded (ProtoSAC and
    /// SAC: the heavy routes go to the ProtoSAC ones, /explain to all).
    #[arg(
        long,
        default_values = [
            "tests/fixtures/models/pendulum-protosac-seed0.safetensors",
            "tests/fixtures/models/pendulum-sac-seed0.safetensors",
        ]
    )]
    model: Vec<PathBuf>,
    #[arg(long, default_value_t = 4)]
    copies: usize,
    /// Seconds between rewrites of the first ProtoSAC checkpoint (each one is a reload).
    #[arg(long, default_value_t = 5)]
    reload_secs: u64,
    /// Seconds of load before the RSS baseline is taken (allocator arenas, worker threads and
    /// the bounded caches fill during it).
    #[arg(long, default_value_t = 60)]
    warmup_secs: u64,
    /// Seconds between RSS samples.
    #[arg(long, default_value_t = 10)]
    sample_secs: u64,
    /// Largest allowed RSS at the end over the baseline (1.10: flat within 10%).
    #[arg(long, default_value_t = 1.10)]
    max_rss_growth: f64,
    /// Pause of the /explain client between requests, ms (0: as fast as it can; on a 2-core
    /// machine shared with builds, 1 ms keeps it from taking a whole core).
    #[arg(long, default_value_t = 1)]
    explain_pause_ms: u64,
    /// States per batch explain request.
    #[arg(long, default_value_t = 64)]
    batch_states: usize,
    /// Episodes per fidelity request.
    #[arg(long, default_value_t = 3)]
    fidelity_episodes: u64,
    /// Episodes per k of each pruning job.
    #[arg(long, default_value_t = 1)]
    pruning_episodes: u64,
    /// Every Nth pruning job is cancelled right after it is submitted (0: none).
    #[arg(long, default_value_t = 4)]
    cancel_every: u64,
    /// Worker threads of the server (default: its own, one per core).
    #[arg(long)]
    server_threads: Option<usize>,
}

/// What one route got: statuses, requests without an answer, latencies (µs, send to last byte).
#[derive(Default)]
struct RouteStats {
    statuses: BTreeMap<u16, u64>,
    no_answer: u64,
    last_no_answer: Option<String>,
    latencies_us: Vec<u32>,
    /// What a pruning job ended as (`done`, `cancelled`, `failed`, or the poll's HTTP status).
    outcomes: BTreeMap<String, u64>,
}

impl RouteStats {
    fn merge(&mut self, other: RouteStats) {
        for (s, n) in other.statuses {
            *self.statuses.entry(s).or_default() += n;
        }
        self.no_answer += other.no_answer;
        self.last_no_answer = other.last_no_answer.or(self.last_no_answer.take());
        self.latencies_us.extend(other.latencies_us);
        for (o, n) in other.outcomes {
            *self.outcomes.entry(o).or_default() += n;
        }
    }

    fn count(&self, class: impl Fn(u16) -> bool) -> u64 {
        self.statuses.iter().filter(|(s, _)| class(**s)).map(|(_, n)| n).sum()
    }
}

/// One client thread: its connection and what its requests got, by route name.
struct Client {
    agent: ureq::Agent,
    base: String,
    stats: BTreeMap<&'static str, RouteStats>,
}

/// A response: status, body, and the `Retry-After` seconds of a 429.
struct Answer {
    status: u16,
    body: Vec<u8>,
    retry_after: Option<u64>,
}

/// The longest body read (a batch of 64 Pendulum breakdowns is ~0.5 MB).
const MAX_BODY_BYTES: u64 = 64 << 20;
/// The longest `Retry-After` a client waits, s (the run has a deadline).
const MAX_RETRY_WAIT_SECS: u64 = 5;

impl Client {
    fn new(base: &str) -> Self {
        Self { agent: serve::agent(), base: base.to_string(), stats: BTreeMap::new() }
    }

    /// Sends one request to `path` (GET without a body, POST with a JSON body, DELETE) and
    /// records it under `route`; None when it got no answer.
    fn call(&mut self, route: &'static str, method: &str, path: &str, body: Option<&str>) -> Option<Answer> {
        let url = format!("{}{path}", self.base);
        let t = Instant::now();
        let sent = match (method, body) {
            ("POST", Some(b)) => self.agent.post(&url).header("content-type", "application/json").send(b),
            ("DELETE", _) => self.agent.delete(&url).call(),
            _ => self.agent.get(&url).call(),
        };
        let read = sent.and_then(|mut r| {
            let status = r.status().as_u16();
            let retry_after = r
                .headers()
                .get("retry-after")
                .and_then(|v| v.to_str().ok())
                .and_then(|v| v.trim().parse().ok());
            let body = r.body_mut().with_config().limit(MAX_BODY_BYTES).read_to_vec()?;
            Ok(Answer { status, body, retry_after })
        });
        let stats = self.stats.entry(route).or_default();
        match read {
            Ok(a) => {
                stats.latencies_us.push(t.elapsed().as_micros().min(u32::MAX as u128) as u32);
                *stats.statuses.entry(a.status).or_default() += 1;
                if a.status == 429 {
                    let wait = a.retry_after.unwrap_or(1).clamp(1, MAX_RETRY_WAIT_SECS);
                    std::thread::sleep(Duration::from_secs(wait));
                }
                Some(a)
            }
            Err(e) => {
                stats.no_answer += 1;
                stats.last_no_answer = Some(format!("{method} {path}: {e}"));
                // A refused or reset connection: a new one for the next request.
                self.agent = serve::agent();
                std::thread::sleep(Duration::from_millis(100));
                None
            }
        }
    }
}

/// A random Pendulum-v1 observation (cos θ, sin θ, θ̇).
fn pendulum_state(rng: &mut ChaCha8Rng) -> [f32; 3] {
    let theta: f32 = rng.gen_range(-std::f32::consts::PI..std::f32::consts::PI);
    let theta_dot: f32 = rng.gen_range(-8.0..8.0);
    [theta.cos(), theta.sin(), theta_dot]
}

fn as_query(s: &[f32]) -> String {
    s.iter().map(|v| format!("{v:.5}")).collect::<Vec<_>>().join(",")
}

/// The models the clients ask about.
#[derive(Clone)]
struct Targets {
    all: Vec<String>,
    /// ProtoSAC models: fidelity, pruning and state.png need prototypes.
    proto: Vec<String>,
    n_prototypes: usize,
}

/// Runs `body` until `deadline` (or `stop`), pausing `pause` between rounds; returns the stats.
fn client_loop(
    base: &str,
    deadline: Instant,
    stop: &AtomicBool,
    pause: Duration,
    mut body: impl FnMut(&mut Client, u64),
) -> ClientStats {
    let mut c = Client::new(base);
    let mut round = 0;
    while Instant::now() < deadline && !stop.load(Ordering::Relaxed) {
        body(&mut c, round);
        round += 1;
        std::thread::sleep(pause);
    }
    c.stats
}

/// Submits a pruning job, cancels it when `cancel`, and polls it to its end; records the time
/// from the 202 to the end under `pruning job (202 → end)`.
fn pruning_round(c: &mut Client, id: &str, episodes: u64, seed: u64, cancel: bool, deadline: Instant) {
    let body = format!(r#"{{"episodes": {episodes}, "seed": {seed}}}"#);
    let Some(a) =
        c.call("POST /api/models/{id}/pruning", "POST", &format!("/api/models/{id}/pruning"), Some(&body))
    else {
        return;
    };
    if a.status != 202 {
        return;
    }
    let Some(job) = serde_json::from_slice::<serde_json::Value>(&a.body).ok().and_then(|v| v["id"].as_u64())
    else {
        return;
    };
    let t = Instant::now();
    if cancel {
        c.call("DELETE /api/jobs/{id}", "DELETE", &format!("/api/jobs/{job}"), None);
    }
    while Instant::now() < deadline + Duration::from_secs(120) {
        let Some(a) = c.call("GET /api/jobs/{id}", "GET", &format!("/api/jobs/{job}"), None) else { return };
        let status = serde_json::from_slice::<serde_json::Value>(&a.body)
            .ok()
            .and_then(|v| v["status"].as_str().map(String::from));
        if a.status != 200 || matches!(status.as_deref(), Some("done" | "failed" | "cancelled")) {
            let stats = c.stats.entry("pruning job (202 → end)").or_default();
            stats.latencies_us.push(t.elapsed().as_micros().min(u32::MAX as u128) as u32);
            let outcome = if a.status == 200 { status.unwrap_or_default() } else { a.status.to_string() };
            *stats.outcomes.entry(outcome).or_default() += 1;
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// One round of a client thread: its connection, the round number, its random stream.
type Round = Box<dyn FnMut(&mut Client, u64, &mut ChaCha8Rng) + Send>;
/// What a client thread hands back: its requests, by route.
type ClientStats = BTreeMap<&'static str, RouteStats>;

/// Spawns every client thread.
fn spawn_clients(
    a: &SoakArgs,
    base: &str,
    t: &Targets,
    deadline: Instant,
    stop: &Arc<AtomicBool>,
) -> Vec<std::thread::JoinHandle<ClientStats>> {
    let mut handles = Vec::new();
    let mut spawn = |seed: u64, pause: Duration, body: Round| {
        let (base, stop) = (base.to_string(), stop.clone());
        let mut body = body;
        handles.push(std::thread::spawn(move || {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            client_loop(&base, deadline, &stop, pause, |c, round| body(c, round, &mut rng))
        }));
    };
    let all = t.all.clone();
    spawn(
        1,
        Duration::from_millis(a.explain_pause_ms),
        Box::new(move |c, _, rng| {
            let id = &all[rng.gen_range(0..all.len())];
            let s = as_query(&pendulum_state(rng));
            c.call("GET /explain", "GET", &format!("/explain?state={s}&model={id}&top=5"), None);
        }),
    );
    let (proto, batch) = (t.proto.clone(), a.batch_states);
    spawn(
        2,
        Duration::from_millis(20),
        Box::new(move |c, _, rng| {
            let id = &proto[rng.gen_range(0..proto.len())];
            let states: Vec<Vec<f32>> = (0..batch).map(|_| pendulum_state(rng).to_vec()).collect();
            let body = serde_json::json!({"states": states, "top": 4}).to_string();
            c.call(
                "POST /api/models/{id}/explain",
                "POST",
                &format!("/api/models/{id}/explain"),
                Some(&body),
            );
        }),
    );
    // Fidelity with a new seed each time (computed, cached up to the cache's cap) and with one of
    // four seeds (cache hits, and identical requests in flight together).
    for (thread, fresh) in [(3, true), (4, false)] {
        let (proto, episodes) = (t.proto.clone(), a.fidelity_episodes);
        spawn(
            thread,
            Duration::from_millis(200),
            Box::new(move |c, round, rng| {
                let id = &proto[rng.gen_range(0..proto.len())];
                let seed = if fresh { 10_000 + round } else { rng.gen_range(0..4) };
                let path = format!("/api/models/{id}/fidelity?episodes={episodes}&seed={seed}");
                c.call("GET /api/models/{id}/fidelity", "GET", &path, None);
            }),
        );
    }
    let (proto, episodes, cancel_every) = (t.proto.clone(), a.pruning_episodes, a.cancel_every);
    spawn(
        5,
        Duration::from_millis(500),
        Box::new(move |c, round, rng| {
            let id = &proto[rng.gen_range(0..proto.len())];
            let cancel = cancel_every > 0 && round % cancel_every == cancel_every - 1;
            pruning_round(c, id, episodes, round, cancel, deadline);
        }),
    );
    let (proto, n) = (t.proto.clone(), t.n_prototypes);
    spawn(
        6,
        Duration::from_millis(20),
        Box::new(move |c, _, rng| {
            let id = &proto[rng.gen_range(0..proto.len())];
            let i = rng.gen_range(0..n);
            let path = format!("/api/models/{id}/prototypes/{i}/state.png");
            c.call("GET /api/models/{id}/prototypes/{i}/state.png", "GET", &path, None);
        }),
    );
    spawn(
        7,
        Duration::from_millis(100),
        Box::new(|c, round, _| {
            c.call("GET /healthz", "GET", "/healthz", None);
            if round % 10 == 0 {
                c.call("GET /readyz", "GET", "/readyz", None);
                c.call("GET /metrics", "GET", "/metrics", None);
                c.call("GET /api/models", "GET", "/api/models", None);
            }
        }),
    );
    handles
}

/// Rewrites `dir/ID.safetensors` with `bytes` every `every` until `deadline` or `stop`: a hidden
/// temporary file (the watcher ignores dot-files) renamed over it. Returns the rewrites made.
fn reloader(
    dir: PathBuf,
    id: String,
    bytes: Vec<u8>,
    every: Duration,
    deadline: Instant,
    stop: Arc<AtomicBool>,
) -> Result<u64> {
    let (tmp, file) = (dir.join(format!(".{id}.safetensors.tmp")), dir.join(format!("{id}.safetensors")));
    let mut n = 0;
    loop {
        let next = Instant::now() + every;
        while Instant::now() < next.min(deadline) && !stop.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(50));
        }
        if Instant::now() >= deadline || stop.load(Ordering::Relaxed) {
            return Ok(n);
        }
        std::fs::write(&tmp, &bytes).with_context(|| format!("writing {}", tmp.display()))?;
        std::fs::rename(&tmp, &file).with_context(|| format!("renaming over {}", file.display()))?;
        n += 1;
    }
}

fn open_fds(server: &Server) -> Option<usize> {
    Some(std::fs::read_dir(format!("/proc/{}/fd", server.0.id())).ok()?.count())
}

/// What else a sample line shows, to tell a leak from memory that fills to a bound: the
/// anonymous part of the RSS (`/proc/PID/smaps_rollup`; the rest is the binary's pages), the
/// server's threads, and its cache and heavy-work gauges from `/metrics`.
fn diagnostics(server: &Server, base: &str) -> String {
    let pid = server.0.id();
    let field = |file: &str, key: &str| {
        std::fs::read_to_string(format!("/proc/{pid}/{file}"))
            .ok()?
            .lines()
            .find_map(|l| l.strip_prefix(key))
            .and_then(|v| v.split_whitespace().next().map(String::from))
    };
    let anon = field("smaps_rollup", "Anonymous:").and_then(|kb| kb.parse::<f64>().ok());
    let threads = field("status", "Threads:").unwrap_or_else(|| "?".into());
    let metrics = serve::agent()
        .get(&format!("{base}/metrics"))
        .call()
        .ok()
        .and_then(|mut r| r.body_mut().read_to_string().ok())
        .unwrap_or_default();
    let gauges: Vec<String> = metrics
        .lines()
        .filter_map(|l| {
            l.strip_prefix("protosac_cache_entries{cache=\"").or(l.strip_prefix("protosac_heavy_jobs_"))
        })
        .filter(|l| !l.contains("_total"))
        .map(|l| l.replace("\"}", ""))
        .collect();
    let anon = anon.map_or("?".into(), |kb| format!("{:.1} MB", kb / 1024.0));
    format!("anon {anon}  threads {threads}  {}", gauges.join("  "))
}

/// One RSS sample: seconds since the load started, MB, open descriptors.
struct Sample {
    at_s: f64,
    rss_mb: f64,
    fds: Option<usize>,
}

/// The median RSS of the samples taken in `[from, to)` seconds, and how many there were.
fn median_rss(samples: &[Sample], from: f64, to: f64) -> Option<(f64, usize)> {
    let mut v: Vec<f64> =
        samples.iter().filter(|s| s.at_s >= from && s.at_s < to).map(|s| s.rss_mb).collect();
    v.sort_by(f64::total_cmp);
    (!v.is_empty()).then(|| (v[v.len() / 2], v.len()))
}

/// Where the RSS is compared: the baseline is the median of the samples in the window right
/// after the warm-up, the end the median of the samples in the last window (the sample after
/// the load stopped included). Not the idle start: during the warm-up the RSS grows with things
/// that are bounded, not leaks (worker and blocking-pool threads started on demand and their
/// allocator arenas, hyper's connection buffers, the fidelity / image / pruning caches filling
/// to their caps), and that would count as growth. Not single samples: under this load one
/// sample swings ±10% with the responses in flight (a batch answer is ~0.5 MB), so one
/// against one would fail or pass by chance. A leak shows as the later median above the earlier.
struct Windows {
    warmup_s: f64,
    window_s: f64,
    duration_s: f64,
}

impl Windows {
    fn new(warmup_secs: u64, duration_s: f64) -> Self {
        // A run too short for the whole warm-up takes a third of it for each part.
        let warmup_s = (warmup_secs as f64).min(duration_s / 3.0);
        let window_s = 60f64.min(duration_s / 3.0);
        Self { warmup_s, window_s, duration_s }
    }

    fn baseline(&self, samples: &[Sample]) -> Option<(f64, usize)> {
        median_rss(samples, self.warmup_s, self.warmup_s + self.window_s)
    }

    fn end(&self, samples: &[Sample]) -> Option<(f64, usize)> {
        median_rss(samples, self.duration_s - self.window_s, f64::INFINITY)
    }
}

/// The value at quantile `q` (nearest rank) of sorted `v`, in ms.
fn quantile_ms(v: &[u32], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let rank = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len());
    v[rank - 1] as f64 / 1000.0
}

pub fn run(a: SoakArgs) -> Result<()> {
    anyhow::ensure!(a.minutes > 0.0 && a.minutes.is_finite(), "--minutes must be > 0, got {}", a.minutes);
    anyhow::ensure!(a.sample_secs >= 1 && a.reload_secs >= 1, "--sample-secs and --reload-secs must be ≥ 1");
    let dir = std::env::temp_dir().join(format!("protosac-bench-soak-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let result = soak(&a, &dir);
    let _ = std::fs::remove_dir_all(&dir);
    result
}

fn targets(base: &str) -> Result<Targets> {
    let mut r = serve::agent().get(&format!("{base}/api/models")).call()?;
    let models: serde_json::Value = serde_json::from_str(&r.body_mut().read_to_string()?)?;
    let models = models.as_array().context("/api/models is not a list")?;
    let id = |m: &serde_json::Value| m["id"].as_str().map(String::from);
    let all: Vec<String> = models.iter().filter_map(id).collect();
    let protos: Vec<&serde_json::Value> = models.iter().filter(|m| m["head"] == "mixture").collect();
    anyhow::ensure!(
        !protos.is_empty(),
        "no ProtoSAC model among --model: fidelity, pruning and state.png need one"
    );
    let n_prototypes = protos.iter().filter_map(|m| m["n_prototypes"].as_u64()).min().unwrap_or(0) as usize;
    anyhow::ensure!(n_prototypes > 0, "the ProtoSAC models list no prototypes");
    Ok(Targets { all, proto: protos.iter().filter_map(|m| id(m)).collect(), n_prototypes })
}

fn soak(a: &SoakArgs, dir: &Path) -> Result<()> {
    let models = dir.join("models");
    std::fs::create_dir_all(&models)?;
    let ids = serve::copy_models(&a.model, a.copies, &models)?;
    let log_path = dir.join("server.stderr");
    let log = std::fs::File::create(&log_path)?;
    let (mut server, base) =
        serve::start_with(&["--models", &models.to_string_lossy()], a.server_threads, Stdio::from(log))?;
    let t = targets(&base)?;
    anyhow::ensure!(t.all.len() == ids.len(), "the server loaded {} of {} models", t.all.len(), ids.len());
    let reloaded = t.proto[0].clone();
    let reload_bytes = std::fs::read(models.join(format!("{reloaded}.safetensors")))?;

    let cpu = inspector_core::runtime::cpu_model();
    let duration = Duration::from_secs_f64(a.minutes * 60.0);
    let windows = Windows::new(a.warmup_secs, duration.as_secs_f64());
    let warmup_s = windows.warmup_s;
    println!(
        "soak: {:.1} min of mixed load on {} models ({} ProtoSAC), {reloaded} rewritten every {} s; warm-up {warmup_s:.0} s; {cpu}",
        a.minutes,
        t.all.len(),
        t.proto.len(),
        a.reload_secs
    );
    let start = Instant::now();
    let deadline = start + duration;
    let stop = Arc::new(AtomicBool::new(false));
    let mut samples = vec![Sample { at_s: 0.0, rss_mb: serve::rss_mb(&server)?, fds: open_fds(&server) }];
    let clients = spawn_clients(a, &base, &t, deadline, &stop);
    let reload = {
        let (dir, id, stop) = (models.clone(), reloaded.clone(), stop.clone());
        let every = Duration::from_secs(a.reload_secs);
        std::thread::spawn(move || reloader(dir, id, reload_bytes, every, deadline, stop))
    };
    let mut died = None;
    let mut next = start + Duration::from_secs(a.sample_secs);
    while Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(100));
        if let Ok(Some(status)) = server.0.try_wait() {
            died = Some(status);
            stop.store(true, Ordering::Relaxed);
            break;
        }
        if Instant::now() >= next && Instant::now() < deadline {
            let s = Sample {
                at_s: start.elapsed().as_secs_f64(),
                rss_mb: serve::rss_mb(&server)?,
                fds: open_fds(&server),
            };
            println!(
                "  {:>5.0} s  RSS {:>6.1} MB  fds {}  {}",
                s.at_s,
                s.rss_mb,
                s.fds.map_or("?".into(), |n| n.to_string()),
                diagnostics(&server, &base)
            );
            samples.push(s);
            next += Duration::from_secs(a.sample_secs);
        }
    }
    let mut stats: BTreeMap<&'static str, RouteStats> = BTreeMap::new();
    for h in clients {
        for (route, s) in h.join().map_err(|_| anyhow::anyhow!("a client thread panicked"))? {
            stats.entry(route).or_default().merge(s);
        }
    }
    let reloads = reload.join().map_err(|_| anyhow::anyhow!("the reload thread panicked"))??;
    if died.is_none() {
        samples.push(Sample {
            at_s: start.elapsed().as_secs_f64(),
            rss_mb: serve::rss_mb(&server)?,
            fds: open_fds(&server),
        });
    }
    let version = serve::agent()
        .get(&format!("{base}/api/models/{reloaded}"))
        .call()
        .ok()
        .and_then(|mut r| r.body_mut().read_to_string().ok())
        .and_then(|b| serde_json::from_str::<serde_json::Value>(&b).ok())
        .and_then(|v| v["version"].as_u64());
    drop(server);
    let log = std::fs::read_to_string(&log_path).unwrap_or_default();
    report(a, &cpu, &stats, &samples, &windows, reloads, version, died, &log)
}

#[allow(clippy::too_many_arguments)]
fn report(
    a: &SoakArgs,
    cpu: &str,
    stats: &BTreeMap<&'static str, RouteStats>,
    samples: &[Sample],
    windows: &Windows,
    reloads: u64,
    version: Option<u64>,
    died: Option<std::process::ExitStatus>,
    log: &str,
) -> Result<()> {
    println!();
    println!("| route | requests | statuses | p50 ms | p99 ms | max ms |");
    println!("|---|---|---|---|---|---|");
    let (mut server_errors, mut no_answer, mut too_many) = (0, 0, 0);
    for (route, s) in stats {
        let mut l = s.latencies_us.clone();
        l.sort_unstable();
        let statuses: Vec<String> = s
            .statuses
            .iter()
            .map(|(st, n)| format!("{st}×{n}"))
            .chain(s.outcomes.iter().map(|(o, n)| format!("{o}×{n}")))
            .collect();
        let mut statuses = statuses.join(" ");
        if s.no_answer > 0 {
            statuses.push_str(&format!(" no answer×{}", s.no_answer));
        }
        println!(
            "| {route} | {} | {statuses} | {:.2} | {:.2} | {:.2} |",
            l.len() as u64 + s.no_answer,
            quantile_ms(&l, 0.50),
            quantile_ms(&l, 0.99),
            l.last().map_or(f64::NAN, |v| *v as f64 / 1000.0)
        );
        if !route.starts_with("pruning job") {
            server_errors += s.count(|st| st >= 500);
            too_many += s.count(|st| st == 429);
        }
        no_answer += s.no_answer;
    }
    let first = &samples[0];
    let last = &samples[samples.len() - 1];
    let peak = samples.iter().map(|s| s.rss_mb).fold(0.0, f64::max);
    let fds = |s: &Sample| s.fds.map_or("?".into(), |n| n.to_string());
    let panicked = log.lines().filter(|l| l.contains("panicked")).count();
    let (w, warmup_s) = (windows.window_s, windows.warmup_s);
    let baseline = windows.baseline(samples);
    let end = windows.end(samples);
    let growth = baseline.zip(end).map(|((b, _), (e, _))| e / b);
    println!();
    println!("| figure | measured |");
    println!("|---|---|");
    println!("| CPU | {cpu} (shared with whatever else runs on the machine) |");
    println!(
        "| load | {:.1} min, {reloads} checkpoint rewrites (served version at the end: {}) |",
        a.minutes,
        version.map_or("?".into(), |v| v.to_string())
    );
    println!("| RSS idle, after loading | {:.1} MB (fds {}) |", first.rss_mb, fds(first));
    let median = |m: Option<(f64, usize)>| {
        m.map_or("no samples".into(), |(v, n)| format!("{v:.1} MB (median of {n})"))
    };
    println!(
        "| RSS baseline, {warmup_s:.0}–{:.0} s (after the warm-up) | {} |",
        warmup_s + w,
        median(baseline)
    );
    println!("| RSS end, last {w:.0} s | {} |", median(end));
    println!(
        "| RSS growth, end over baseline | {} (limit {:+.0}%) |",
        growth.map_or("?".into(), |g| format!("{:+.1}%", 100.0 * (g - 1.0))),
        100.0 * (a.max_rss_growth - 1.0)
    );
    println!(
        "| RSS last sample, at {:.0} s (load stopped) | {:.1} MB (fds {}); peak {peak:.1} MB |",
        last.at_s,
        last.rss_mb,
        fds(last)
    );
    println!("| 5xx | {server_errors} |");
    println!("| 429 (queue full, honoured) | {too_many} |");
    println!("| requests without an answer | {no_answer} |");
    println!("| \"panicked\" in the server's stderr | {panicked} |");
    let mut failures = Vec::new();
    if let Some(status) = died {
        failures.push(format!("the server exited during the soak ({status})"));
    }
    match (baseline, end, growth) {
        (Some((b, _)), Some((e, _)), Some(g)) if g > a.max_rss_growth => failures.push(format!(
            "RSS grew from {b:.1} MB (baseline) to {e:.1} MB (end), over ×{}",
            a.max_rss_growth
        )),
        (_, _, None) if died.is_none() => {
            failures.push("too few RSS samples to compare (a longer --minutes)".into())
        }
        _ => {}
    }
    if server_errors > 0 {
        failures.push(format!("{server_errors} 5xx answers"));
    }
    if no_answer > 0 {
        let last_error = stats.values().find_map(|s| s.last_no_answer.clone()).unwrap_or_default();
        failures.push(format!("{no_answer} requests got no answer (last: {last_error})"));
    }
    if panicked > 0 {
        let line = log.lines().find(|l| l.contains("panicked")).unwrap_or_default();
        failures.push(format!("the server panicked {panicked} time(s): {line}"));
    }
    anyhow::ensure!(failures.is_empty(), "soak failed: {}", failures.join("; "));
    println!("soak passed");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn samples(rss: &[(f64, f64)]) -> Vec<Sample> {
        rss.iter().map(|&(at_s, rss_mb)| Sample { at_s, rss_mb, fds: None }).collect()
    }

    #[test]
    fn quantiles_are_nearest_rank() {
        let v: Vec<u32> = (1..=100).map(|ms| ms * 1000).collect();
        assert_eq!((quantile_ms(&v, 0.5), quantile_ms(&v, 0.99)), (50.0, 99.0));
        assert_eq!(quantile_ms(&[7000], 0.99), 7.0);
        assert!(quantile_ms(&[], 0.5).is_nan());
    }

    #[test]
    fn the_baseline_is_after_the_warm_up_and_the_end_the_last_window() {
        let w = Windows::new(60, 600.0);
        assert_eq!((w.warmup_s, w.window_s), (60.0, 60.0));
        // Idle 16 MB, warm-up climb, then a swinging plateau: no growth.
        let mut rss = vec![(0.0, 16.0), (10.0, 30.0), (50.0, 45.0)];
        rss.extend((6..=59).map(|k| (k as f64 * 10.0, if k % 2 == 0 { 45.0 } else { 55.0 })));
        rss.push((600.5, 44.0));
        let s = samples(&rss);
        assert_eq!(w.baseline(&s), Some((55.0, 6)));
        assert_eq!(w.end(&s), Some((45.0, 7)));
        // A short run: a third each.
        let short = Windows::new(60, 60.0);
        assert_eq!((short.warmup_s, short.window_s), (20.0, 20.0));
    }
}
