//! `protosac-bench serve`: the explanation server's figures, against its targets.
//!
//! - `/explain` throughput and p99 latency with wrk (loopback, 32 connections) vs a bare axum
//!   route answering "ok" on the same runtime, measured in the same run, interleaved;
//! - fidelity over 30 Pendulum episodes and a full pruning sweep, timed through the API;
//! - the server's RSS with ten models loaded.

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

#[derive(clap::Args)]
pub struct ServeBenchArgs {
    /// Checkpoints to load, copied round-robin until --copies models are loaded.
    #[arg(long, default_value = "tests/fixtures/models/pendulum-protosac-seed0.safetensors")]
    model: Vec<PathBuf>,
    #[arg(long, default_value_t = 10)]
    copies: usize,
    /// Seconds per wrk run.
    #[arg(long, default_value_t = 10)]
    duration: u64,
    #[arg(long, default_value_t = 32)]
    connections: usize,
    /// wrk threads. One for a 2-core machine: with two, wrk's threads and the server's workers
    /// share the two cores and the scheduler's time slices show up as p99 even for the bare
    /// route (docs/server.md, "Performance").
    #[arg(long, default_value_t = 1)]
    wrk_threads: usize,
    /// Baseline/explain pairs to run.
    #[arg(long, default_value_t = 2)]
    repeats: usize,
    /// Worker threads of both servers, the same for both so the comparison stays fair
    /// (default: tokio's, one per core).
    #[arg(long)]
    server_threads: Option<usize>,
    /// The state /explain is asked about.
    #[arg(long, default_value = "0.3,-0.95,2.5")]
    state: protosac_cli::cli::args::Vector,
}

/// Kills the child when dropped, so a failed benchmark leaves no server behind.
pub(crate) struct Server(pub(crate) Child);

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

pub(crate) fn agent() -> ureq::Agent {
    ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(120)))
        .build()
        .into()
}

fn get(url: &str) -> Result<(u16, String)> {
    let mut r = agent().get(url).call().with_context(|| format!("GET {url}"))?;
    Ok((r.status().as_u16(), r.body_mut().read_to_string()?))
}

fn post(url: &str, body: &str) -> Result<(u16, String)> {
    let mut r = agent()
        .post(url)
        .header("content-type", "application/json")
        .send(body)
        .with_context(|| format!("POST {url}"))?;
    Ok((r.status().as_u16(), r.body_mut().read_to_string()?))
}

fn start(args: &[&str], threads: Option<usize>) -> Result<(Server, String)> {
    start_with(args, threads, Stdio::null())
}

/// Starts `protosac-serve` (built beside this binary) with `args` on a free loopback port, its
/// stderr to `stderr`, and waits until it is ready; returns it and its base URL.
pub(crate) fn start_with(args: &[&str], threads: Option<usize>, stderr: Stdio) -> Result<(Server, String)> {
    let exe = std::env::current_exe()?.with_file_name("protosac-serve");
    anyhow::ensure!(exe.exists(), "{} not found: run `cargo build --release`", exe.display());
    let port = free_port()?;
    let addr = format!("127.0.0.1:{port}");
    let mut cmd = Command::new(&exe);
    cmd.args(args).args(["--addr", &addr]).stdout(Stdio::null()).stderr(stderr);
    if let Some(n) = threads {
        cmd.args(["--threads", &n.to_string()]);
    }
    let child = cmd.spawn()?;
    let server = Server(child);
    let base = format!("http://{addr}");
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let probe =
            if args.contains(&"--bench-baseline") { format!("{base}/ok") } else { format!("{base}/readyz") };
        if get(&probe).map(|(s, _)| s == 200).unwrap_or(false) {
            break;
        }
        anyhow::ensure!(Instant::now() < deadline, "the server did not become ready in 30 s");
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok((server, base))
}

pub(crate) fn rss_mb(server: &Server) -> Result<f64> {
    let status = std::fs::read_to_string(format!("/proc/{}/status", server.0.id()))?;
    let kb: f64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .context("no VmRSS")?;
    Ok(kb / 1024.0)
}

/// (requests/s, p99 in ms) from wrk's output.
struct WrkResult {
    rps: f64,
    p99_ms: f64,
    non_2xx: u64,
}

fn parse_latency(s: &str) -> Option<f64> {
    let (num, unit) = s.trim().split_at(s.trim().find(|c: char| c.is_alphabetic())?);
    let v: f64 = num.parse().ok()?;
    Some(match unit {
        "us" => v / 1000.0,
        "ms" => v,
        "s" => v * 1000.0,
        "m" => v * 60_000.0,
        _ => return None,
    })
}

fn wrk(url: &str, a: &ServeBenchArgs) -> Result<WrkResult> {
    let out = Command::new("wrk")
        .args([
            "-t",
            &a.wrk_threads.to_string(),
            "-c",
            &a.connections.to_string(),
            "-d",
            &format!("{}s", a.duration),
            "--latency",
            url,
        ])
        .output()
        .context("running wrk (Debian package `wrk`; `make setup-test` installs it)")?;
    let text = String::from_utf8_lossy(&out.stdout);
    anyhow::ensure!(out.status.success(), "wrk failed: {text}{}", String::from_utf8_lossy(&out.stderr));
    let rps = text
        .lines()
        .find_map(|l| l.trim().strip_prefix("Requests/sec:"))
        .and_then(|v| v.trim().parse().ok())
        .with_context(|| format!("no Requests/sec in wrk output:\n{text}"))?;
    let p99_ms = text
        .lines()
        .find_map(|l| l.trim().strip_prefix("99%"))
        .and_then(parse_latency)
        .with_context(|| format!("no 99% latency in wrk output:\n{text}"))?;
    let non_2xx = text
        .lines()
        .find_map(|l| l.trim().strip_prefix("Non-2xx or 3xx responses:"))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or(0);
    Ok(WrkResult { rps, p99_ms, non_2xx })
}

/// Copies `models` round-robin into `dir` as `m0.safetensors` … until `copies` are there;
/// returns their ids.
pub(crate) fn copy_models(models: &[PathBuf], copies: usize, dir: &Path) -> Result<Vec<String>> {
    anyhow::ensure!(!models.is_empty() && copies >= 1, "need at least one --model and --copies ≥ 1");
    let mut ids = Vec::new();
    for k in 0..copies {
        let src = &models[k % models.len()];
        let id = format!("m{k}");
        std::fs::copy(src, dir.join(format!("{id}.safetensors")))
            .with_context(|| format!("copying {}", src.display()))?;
        ids.push(id);
    }
    Ok(ids)
}

pub fn run(a: ServeBenchArgs) -> Result<()> {
    let dir = std::env::temp_dir().join(format!("protosac-bench-serve-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let result = bench(&a, &dir);
    let _ = std::fs::remove_dir_all(&dir);
    result
}

fn bench(a: &ServeBenchArgs, dir: &Path) -> Result<()> {
    let ids = copy_models(&a.model, a.copies, dir)?;
    let (server, base) = start(&["--models", &dir.to_string_lossy()], a.server_threads)?;
    let (_, models) = get(&format!("{base}/api/models"))?;
    let loaded = serde_json::from_str::<serde_json::Value>(&models)?.as_array().map(|m| m.len()).unwrap_or(0);
    anyhow::ensure!(loaded == ids.len(), "the server loaded {loaded} of {} models", ids.len());
    let rss_loaded = rss_mb(&server)?;
    let proto = ids[0].clone();
    let explain_url = format!("{base}/explain?state={}&model={proto}", a.state);
    let (status, body) = get(&explain_url)?;
    anyhow::ensure!(status == 200, "/explain answered {status}: {body}");

    // Fidelity, 30 episodes; a new seed each time so the cache never answers.
    let mut fid_times = Vec::new();
    for seed in 0..3 {
        let t = Instant::now();
        let (s, b) = get(&format!("{base}/api/models/{proto}/fidelity?episodes=30&seed={}", 1000 + seed))?;
        anyhow::ensure!(s == 200, "fidelity answered {s}: {b}");
        fid_times.push(t.elapsed().as_secs_f64());
    }
    // A full pruning sweep (k = 0 … N−1), 30 episodes each.
    let t = Instant::now();
    let (s, b) = post(&format!("{base}/api/models/{proto}/pruning"), r#"{"episodes": 30, "seed": 7}"#)?;
    anyhow::ensure!(s == 202, "pruning answered {s}: {b}");
    let job = serde_json::from_str::<serde_json::Value>(&b)?["id"].as_u64().context("no job id")?;
    let n_protos = loop {
        let (_, v) = get(&format!("{base}/api/jobs/{job}"))?;
        let v: serde_json::Value = serde_json::from_str(&v)?;
        match v["status"].as_str() {
            Some("done") => break v["result"]["points"].as_array().map(|p| p.len()).unwrap_or(0),
            Some("failed") => anyhow::bail!("the sweep failed: {}", v["error"]),
            _ => std::thread::sleep(Duration::from_millis(20)),
        }
    };
    let sweep_s = t.elapsed().as_secs_f64();

    // Throughput: baseline and /explain interleaved.
    let (baseline, baseline_base) = start(&["--bench-baseline"], a.server_threads)?;
    let mut rows = Vec::new();
    for r in 0..a.repeats {
        let b = wrk(&format!("{baseline_base}/ok"), a)?;
        let e = wrk(&explain_url, a)?;
        println!(
            "run {} (wrk {} thread(s), server workers {}): bare route {:.0} req/s (p99 {:.2} ms) | /explain {:.0} req/s (p99 {:.2} ms, non-2xx {}) | ratio {:.1}%",
            r + 1,
            a.wrk_threads,
            a.server_threads.map(|n| n.to_string()).unwrap_or_else(|| "per core".into()),
            b.rps,
            b.p99_ms,
            e.rps,
            e.p99_ms,
            e.non_2xx,
            100.0 * e.rps / b.rps
        );
        anyhow::ensure!(e.non_2xx == 0, "/explain answered {} non-2xx responses under load", e.non_2xx);
        rows.push((b, e));
    }
    drop(baseline);
    let rss_after = rss_mb(&server)?;
    let best = rows.iter().map(|(b, e)| e.rps / b.rps).fold(0.0, f64::max);
    let mean_ratio = rows.iter().map(|(b, e)| e.rps / b.rps).sum::<f64>() / rows.len() as f64;
    let worst_p99 = rows.iter().map(|(_, e)| e.p99_ms).fold(0.0, f64::max);
    let fid_mean = fid_times.iter().sum::<f64>() / fid_times.len() as f64;
    let verdict = |ok: bool| if ok { "PASS" } else { "FAIL" };
    println!();
    println!("| figure | measured | target | |");
    println!("|---|---|---|---|");
    println!(
        "| /explain vs bare route (wrk, {} conns, {} s × {}) | {:.1}% mean, {:.1}% best | ≥ 40% | {} |",
        a.connections,
        a.duration,
        a.repeats,
        100.0 * mean_ratio,
        100.0 * best,
        verdict(mean_ratio >= 0.4)
    );
    println!("| /explain p99 | {worst_p99:.2} ms (worst run) | ≤ 2 ms | {} |", verdict(worst_p99 <= 2.0));
    println!(
        "| fidelity, 30 episodes | {fid_mean:.3} s (mean of 3) | ≤ 1 s | {} |",
        verdict(fid_mean <= 1.0)
    );
    println!(
        "| pruning sweep, {n_protos} prototypes × 30 episodes | {sweep_s:.2} s | ≤ 15 s | {} |",
        verdict(sweep_s <= 15.0)
    );
    println!(
        "| RSS, {} models | {rss_loaded:.1} MB loaded, {rss_after:.1} MB after the runs | ≤ 150 MB | {} |",
        ids.len(),
        verdict(rss_after.max(rss_loaded) <= 150.0)
    );
    Ok(())
}
