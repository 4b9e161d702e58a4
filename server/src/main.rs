//! `protosac-serve`: the explanation server (`protosac serve` hands over to this binary, which
//! does not load libtorch).

use clap::Parser;

/// mimalloc: an explanation allocates ~100 small buffers, and glibc's malloc was a large share
/// of the server's CPU under load (docs/server.md, "Performance").
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;
use std::path::PathBuf;
use std::time::Duration;

/// The most a shutdown waits for blocking tasks (a checkpoint being read) after serving ends.
const SHUTDOWN_BLOCKING_WAIT: Duration = Duration::from_secs(1);

#[derive(Parser)]
#[command(
    name = "protosac serve",
    version,
    about = "Serve explanations of the checkpoints in a directory, with a dashboard"
)]
struct Args {
    /// Directory of checkpoints (searched recursively for *.safetensors, watched for changes).
    #[arg(long, required_unless_present = "bench_baseline")]
    models: Option<PathBuf>,
    /// Address to listen on; a non-loopback address requires --token.
    #[arg(long, default_value = "127.0.0.1:8080")]
    addr: std::net::SocketAddr,
    /// Require `Authorization: Bearer <T>` on /api, /explain and /readyz. Prefer PROTOSAC_TOKEN
    /// or --token-file: a command line is visible to every local user in `ps`.
    #[arg(long, env = "PROTOSAC_TOKEN", hide_env_values = true, conflicts_with = "token_file")]
    token: Option<String>,
    /// Read the token from this file (its first line; keep the file private, e.g. mode 600).
    #[arg(long, value_name = "FILE")]
    token_file: Option<PathBuf>,
    /// Without a token, also answer requests whose Host header is NAME (localhost and loopback
    /// addresses are always answered); repeatable.
    #[arg(long, value_name = "NAME")]
    allow_host: Vec<String>,
    /// Without a token, answer any Host header (a web page can then read this server through
    /// DNS rebinding; prefer --token or --allow-host).
    #[arg(long)]
    allow_remote: bool,
    /// The most open connections; beyond it the oldest idle one is closed.
    #[arg(long, default_value_t = protosac_server::connections::DEFAULT_MAX_CONNECTIONS as u64,
          value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    max_connections: u64,
    /// A request's head must arrive within this many seconds (also the idle keep-alive timeout).
    #[arg(long, default_value_t = protosac_server::connections::DEFAULT_HEADER_READ_TIMEOUT.as_secs_f64())]
    header_timeout_secs: f64,
    /// Checkpoint files larger than this many MiB are refused (listed under /readyz), not read.
    #[arg(long, default_value_t = protosac_server::registry::DEFAULT_MAX_CHECKPOINT_BYTES >> 20,
          value_parser = clap::value_parser!(u64).range(1..=1 << 20))]
    max_checkpoint_mib: u64,
    /// After SIGINT/SIGTERM, requests in flight get this many seconds before the server exits.
    #[arg(long, default_value_t = protosac_server::connections::DEFAULT_SHUTDOWN_GRACE.as_secs_f64())]
    shutdown_grace_secs: f64,
    /// CPU-heavy computations (fidelity, batch explain, state.png, pruning sweeps) running at
    /// once [default: one per core].
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=4096))]
    heavy_workers: Option<u64>,
    /// Heavy computations that may wait for a worker; beyond it requests get 429 with Retry-After.
    #[arg(long, default_value_t = protosac_server::heavy::DEFAULT_QUEUE as u64,
          value_parser = clap::value_parser!(u64).range(0..=1_000_000))]
    heavy_queue: u64,
    /// The most states one POST /api/models/{id}/explain may hold (more: 413).
    #[arg(long, default_value_t = protosac_server::MAX_BATCH as u64,
          value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    max_batch_states: u64,
    /// MiB that large answers (batch explains) waiting to be written may hold at once; beyond
    /// it 429 with Retry-After.
    #[arg(long, default_value_t = (protosac_server::heavy::DEFAULT_ANSWER_BUDGET_BYTES >> 20) as u64,
          value_parser = clap::value_parser!(u64).range(1..=1 << 20))]
    answer_budget_mib: u64,
    /// How often to look for new or changed checkpoints, in milliseconds.
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(50..=3_600_000))]
    poll_ms: u64,
    /// Worker threads (default: one per core).
    #[arg(long)]
    threads: Option<usize>,
    /// Benchmark baseline: serve only a bare `GET /ok` answering "ok", on the same runtime
    /// (what `protosac-bench serve` compares /explain against).
    #[arg(long, hide = true)]
    bench_baseline: bool,
}

/// Seconds as a duration, refusing what is not a positive finite number of at most a day.
fn seconds(option: &str, v: f64) -> Duration {
    const MAX_SECONDS: f64 = 86_400.0;
    if !(v.is_finite() && v > 0.0 && v <= MAX_SECONDS) {
        eprintln!("error: --{option} {v}: must be a number of seconds in (0, {MAX_SECONDS}]");
        std::process::exit(2);
    }
    Duration::from_secs_f64(v)
}

/// The token of --token-file: its first line, which must not be empty.
fn read_token_file(path: &std::path::Path) -> anyhow::Result<String> {
    let text =
        std::fs::read_to_string(path).map_err(|e| anyhow::anyhow!("--token-file {}: {e}", path.display()))?;
    let token = text.lines().next().unwrap_or("").trim().to_string();
    anyhow::ensure!(!token.is_empty(), "--token-file {}: the file's first line is empty", path.display());
    Ok(token)
}

fn main() {
    let a = Args::parse();
    let token = match &a.token_file {
        Some(f) => match read_token_file(f) {
            Ok(t) => Some(t),
            Err(e) => {
                eprintln!("error: {e:#}");
                std::process::exit(1);
            }
        },
        None => a.token.filter(|t| !t.is_empty()),
    };
    let opts = protosac_server::ServeOptions {
        models: a.models.unwrap_or_default(),
        addr: a.addr,
        token,
        poll: Duration::from_millis(a.poll_ms),
        limits: protosac_server::connections::ConnLimits {
            max_connections: a.max_connections as usize,
            header_read_timeout: seconds("header-timeout-secs", a.header_timeout_secs),
            shutdown_grace: seconds("shutdown-grace-secs", a.shutdown_grace_secs),
        },
        allow_hosts: a
            .allow_host
            .iter()
            .map(|h| h.trim().trim_end_matches('.').to_ascii_lowercase())
            .collect(),
        allow_remote: a.allow_remote,
        max_checkpoint_bytes: a.max_checkpoint_mib << 20,
        heavy: protosac_server::heavy::HeavyLimits {
            workers: a
                .heavy_workers
                .map(|n| n as usize)
                .unwrap_or_else(protosac_server::heavy::default_workers),
            queue: a.heavy_queue as usize,
            max_batch_states: a.max_batch_states as usize,
            answer_budget_bytes: (a.answer_budget_mib as usize) << 20,
        },
    };
    let grace = opts.limits.shutdown_grace;
    let mut rt = tokio::runtime::Builder::new_multi_thread();
    rt.enable_all();
    if let Some(n) = a.threads.filter(|&n| n > 0) {
        rt.worker_threads(n);
    }
    let result = rt.build().map_err(anyhow::Error::from).and_then(|rt| {
        let r = if a.bench_baseline {
            rt.block_on(protosac_server::serve_baseline(opts.addr))
        } else {
            rt.block_on(protosac_server::serve(opts))
        };
        // A checkpoint read on a blocking thread must not keep the process alive past the
        // shutdown bound (dropping a runtime waits for its blocking tasks).
        rt.shutdown_timeout(grace.min(SHUTDOWN_BLOCKING_WAIT));
        r
    });
    if let Err(e) = result {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
