//! `protosac-serve`: the explanation server (`protosac serve` hands over to this binary, which
//! does not load libtorch).

use clap::Parser;
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "protosac serve",
    version,
    about = "Serve explanations of the checkpoints in a directory, with a dashboard"
)]
struct Args {
    /// Directory of checkpoints (searched recursively for *.safetensors, watched for changes).
    #[arg(long)]
    models: PathBuf,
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
}

fn main() {
    let a = Args::parse();
    let opts = protosac_server::ServeOptions {
        models: a.models,
        addr: a.addr,
        token: a.token.filter(|t| !t.is_empty()),
        poll: std::time::Duration::from_millis(a.poll_ms),
    };
    let mut rt = tokio::runtime::Builder::new_multi_thread();
    rt.enable_all();
    if let Some(n) = a.threads.filter(|&n| n > 0) {
        rt.worker_threads(n);
    }
    let result =
        rt.build().map_err(anyhow::Error::from).and_then(|rt| rt.block_on(protosac_server::serve(opts)));
    if let Err(e) = result {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
