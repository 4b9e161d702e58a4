//! `protosac-serve`: the explanation server (`protosac serve` hands over to this binary, which
//! does not load libtorch).

use clap::Parser;

/// mimalloc: an explanation allocates ~100 small buffers, and glibc's malloc was a large share
/// of the server's CPU under load (docs/server.md, "Performance").
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;
use std::path::PathBuf;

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
    /// Require `Authorization: Bearer <T>` on /api and /explain (also read from PROTOSAC_TOKEN).
    #[arg(long, env = "PROTOSAC_TOKEN", hide_env_values = true)]
    token: Option<String>,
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

fn main() {
    let a = Args::parse();
    let opts = protosac_server::ServeOptions {
        models: a.models.unwrap_or_default(),
        addr: a.addr,
        token: a.token.filter(|t| !t.is_empty()),
        poll: std::time::Duration::from_millis(a.poll_ms),
    };
    let mut rt = tokio::runtime::Builder::new_multi_thread();
    rt.enable_all();
    if let Some(n) = a.threads.filter(|&n| n > 0) {
        rt.worker_threads(n);
    }
    let result = rt.build().map_err(anyhow::Error::from).and_then(|rt| {
        if a.bench_baseline {
            rt.block_on(protosac_server::serve_baseline(opts.addr))
        } else {
            rt.block_on(protosac_server::serve(opts))
        }
    });
    if let Err(e) = result {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
