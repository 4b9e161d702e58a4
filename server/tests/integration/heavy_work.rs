//! Heavy work under bounds, against the real `protosac-serve` (issue 19, part 4): requests
//! beyond the pool and its queue get 429 with `Retry-After` (never a 5xx) while `/healthz` keeps
//! answering; identical fidelity requests share one computation; a client that disconnects
//! cancels its computation; `DELETE /api/jobs/{id}` cancels a pruning sweep; batch explains over
//! `--max-batch-states` or the answer cap get 413; a reloaded model's cached results are dropped.
//! What happened is read from `/metrics` (`protosac_heavy_jobs_*`, `protosac_cache_entries`),
//! never from timings, except one generous bound on `/healthz`.

use crate::common::{fixture_dir, fixtures, heavy, http, Launch, Server, MODELS};
use std::io::{Read, Write};
use std::net::{Shutdown, TcpStream};
use std::time::{Duration, Instant};

const PROTO: &str = MODELS[0];

/// Fidelity over this many episodes runs for seconds on the fixture (30 prototypes, 40,000
/// states), long enough to be seen running, waited on and cancelled.
const LONG_EPISODES: u32 = 200;

fn launch(args: &[&str]) -> Server {
    Server::launch(Launch { models: fixture_dir(), args, ..Default::default() })
}

fn fidelity_path(episodes: u32, seed: u32) -> String {
    format!("/api/models/{PROTO}/fidelity?episodes={episodes}&seed={seed}")
}

/// A connection that has sent `GET path` and waits for its answer.
fn send_get(s: &Server, path: &str) -> TcpStream {
    let mut c = TcpStream::connect(s.url.trim_start_matches("http://")).unwrap();
    c.write_all(format!("GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n").as_bytes())
        .unwrap();
    c
}

/// Reads the answer on `c` to EOF: (status, head, body).
fn answer(mut c: TcpStream) -> (u16, String, String) {
    c.set_read_timeout(Some(Duration::from_secs(120))).unwrap();
    let mut out = Vec::new();
    let _ = c.read_to_end(&mut out);
    let text = String::from_utf8_lossy(&out).into_owned();
    let status = text.split(' ').nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    (status, head.to_ascii_lowercase(), body.to_string())
}

/// The value of the metric line `series` (name and labels exactly), 0 when absent.
fn metric(s: &Server, series: &str) -> f64 {
    let text = http().get(&format!("{}/metrics", s.url)).call().unwrap().body_mut().read_to_string().unwrap();
    text.lines()
        .find_map(|l| l.strip_prefix(series).and_then(|v| v.strip_prefix(' ')))
        .map(|v| v.trim().parse().unwrap())
        .unwrap_or(0.0)
}

fn heavy_metric(s: &Server, name: &str, kind: &str) -> f64 {
    metric(s, &format!("protosac_heavy_jobs_{name}_total{{kind=\"{kind}\"}}"))
}

/// Polls `done` every 20 ms until it holds; panics with `what` after `limit` (a generous bound
/// for something that must happen, never a measured duration).
fn wait_for(what: &str, limit: Duration, mut done: impl FnMut() -> bool) {
    let deadline = Instant::now() + limit;
    while !done() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Whether any request on `route` was answered with a 5xx.
fn any_5xx(s: &Server, route: &str) -> bool {
    let text = http().get(&format!("{}/metrics", s.url)).call().unwrap().body_mut().read_to_string().unwrap();
    text.lines().any(|l| {
        l.starts_with(&format!("protosac_http_requests_total{{route=\"{route}\",status=\"5"))
            || l.starts_with(&format!("protosac_http_requests_total{{route=\"{route}\",status=\"other\""))
    })
}

#[test]
fn beyond_the_pool_and_queue_requests_get_429_and_healthz_stays_fast() {
    let _one_at_a_time = heavy();
    let s = launch(&["--heavy-workers", "1", "--heavy-queue", "1"]);
    // Six different computations: one runs, one waits, four are refused.
    let conns: Vec<TcpStream> =
        (0..6).map(|seed| send_get(&s, &fidelity_path(LONG_EPISODES, seed))).collect();
    wait_for("every request admitted or refused", Duration::from_secs(30), || {
        heavy_metric(&s, "started", "fidelity") + heavy_metric(&s, "rejected", "fidelity") == 6.0
    });
    let rejected = heavy_metric(&s, "rejected", "fidelity");
    assert!(rejected >= 1.0, "nothing was refused with one worker and a queue of one");
    wait_for("a computation running", Duration::from_secs(30), || {
        metric(&s, "protosac_heavy_jobs_running") == 1.0
    });

    // /healthz answers while the pool is saturated (it never waits on the pool).
    let agent = http();
    let mut latencies: Vec<Duration> = (0..200)
        .map(|_| {
            let t = Instant::now();
            let res = agent.get(&format!("{}/healthz", s.url)).call().unwrap();
            assert_eq!(res.status().as_u16(), 200);
            t.elapsed()
        })
        .collect();
    latencies.sort();
    let p99 = latencies[latencies.len() * 99 / 100 - 1];
    println!(
        "/healthz with the heavy pool saturated: p50 {:?}, p99 {p99:?}, max {:?} (200 requests)",
        latencies[latencies.len() / 2],
        latencies[latencies.len() - 1]
    );
    assert!(p99 < Duration::from_secs(1), "/healthz p99 {p99:?} while heavy work runs");
    assert_eq!(metric(&s, "protosac_heavy_jobs_running"), 1.0, "still saturated while measured");

    // The refused ones answered at once: 429, Retry-After, the JSON error. Dropping the
    // others cancels their computations, so the test does not wait for them.
    let mut refused = 0;
    for c in conns {
        c.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
        let mut peek = [0u8; 1];
        if matches!(c.peek(&mut peek), Ok(n) if n > 0) {
            let (status, head, body) = answer(c);
            assert_eq!(status, 429, "{head}\n{body}");
            assert!(head.contains("\r\nretry-after: 2"), "{head}");
            let v: serde_json::Value = serde_json::from_str(&body).unwrap();
            assert!(v["error"].as_str().unwrap().contains("--heavy-queue"), "{body}");
            refused += 1;
        } else {
            let _ = c.shutdown(Shutdown::Both);
        }
    }
    assert_eq!(refused as f64, rejected);
    wait_for("the abandoned computations cancelled", Duration::from_secs(60), || {
        metric(&s, "protosac_heavy_jobs_running") == 0.0 && metric(&s, "protosac_heavy_jobs_queued") == 0.0
    });
    assert!(!any_5xx(&s, "/api/models/{id}/fidelity"), "a 5xx under saturation");
}

#[test]
fn identical_fidelity_requests_share_one_computation() {
    let _one_at_a_time = heavy();
    // No queue: without sharing, three of the four would be refused.
    let s = launch(&["--heavy-workers", "1", "--heavy-queue", "0"]);
    let url = format!("{}{}", s.url, fidelity_path(50, 7));
    let bodies: Vec<(u16, String)> = std::thread::scope(|scope| {
        let threads: Vec<_> = (0..4)
            .map(|_| {
                scope.spawn(|| {
                    let mut res = http().get(&url).call().unwrap();
                    (res.status().as_u16(), res.body_mut().read_to_string().unwrap())
                })
            })
            .collect();
        threads.into_iter().map(|t| t.join().unwrap()).collect()
    });
    for (status, body) in &bodies {
        assert_eq!(*status, 200, "{body}");
        assert_eq!(body, &bodies[0].1, "every request gets the same report");
    }
    // One computation; the others joined it (or, arriving after it ended, hit the cache).
    assert_eq!(heavy_metric(&s, "started", "fidelity"), 1.0);
    assert_eq!(heavy_metric(&s, "rejected", "fidelity"), 0.0);
    println!("joined: {}", heavy_metric(&s, "joined", "fidelity"));
}

#[test]
fn a_client_that_disconnects_cancels_its_computation() {
    let _one_at_a_time = heavy();
    let s = launch(&[]);
    let c = send_get(&s, &fidelity_path(LONG_EPISODES, 99));
    wait_for("the computation running", Duration::from_secs(30), || {
        metric(&s, "protosac_heavy_jobs_running") == 1.0
    });
    c.shutdown(Shutdown::Both).unwrap();
    drop(c);
    wait_for("the computation cancelled", Duration::from_secs(60), || {
        heavy_metric(&s, "cancelled", "fidelity") == 1.0
    });
    // It stopped at the flag rather than running to its end.
    assert_eq!(heavy_metric(&s, "finished", "fidelity"), 0.0);
    assert_eq!(metric(&s, "protosac_heavy_jobs_running"), 0.0);
    // And nothing of it was cached: the same request computes again.
    let (status, _, body) = answer(send_get(&s, &fidelity_path(1, 99)));
    assert_eq!(status, 200, "{body}");
}

fn post_json(s: &Server, path: &str, body: &str) -> (u16, serde_json::Value) {
    let mut res = http()
        .post(&format!("{}{path}", s.url))
        .header("content-type", "application/json")
        .send(body)
        .unwrap();
    let status = res.status().as_u16();
    let text = res.body_mut().read_to_string().unwrap();
    (status, serde_json::from_str(&text).unwrap_or(serde_json::Value::Null))
}

fn delete(s: &Server, path: &str) -> (u16, String) {
    let mut res = http().delete(&format!("{}{path}", s.url)).call().unwrap();
    (res.status().as_u16(), res.body_mut().read_to_string().unwrap())
}

fn job(s: &Server, id: u64) -> serde_json::Value {
    let text =
        http().get(&format!("{}/api/jobs/{id}", s.url)).call().unwrap().body_mut().read_to_string().unwrap();
    serde_json::from_str(&text).unwrap()
}

#[test]
fn delete_cancels_a_pruning_job() {
    let _one_at_a_time = heavy();
    let s = launch(&[]);
    let pruning = format!("/api/models/{PROTO}/pruning");
    // 30 ks of 100 episodes: far longer than the test.
    let (status, view) = post_json(&s, &pruning, r#"{"episodes": 100, "seed": 5}"#);
    assert_eq!(status, 202, "{view}");
    let id = view["id"].as_u64().unwrap();
    wait_for("the sweep running", Duration::from_secs(30), || job(&s, id)["status"] == "running");
    let (status, body) = delete(&s, &format!("/api/jobs/{id}"));
    assert_eq!(status, 202, "{body}");
    let v: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert_eq!(v["status"], "cancelled", "{v}");
    assert_eq!(job(&s, id)["status"], "cancelled");
    // Already ended: 204, nothing changes. Unknown: 404. Not a number: 400.
    assert_eq!(delete(&s, &format!("/api/jobs/{id}")).0, 204);
    assert_eq!(job(&s, id)["status"], "cancelled");
    let (status, body) = delete(&s, "/api/jobs/987654");
    assert_eq!(status, 404, "{body}");
    assert!(body.contains("no job 987654"), "{body}");
    assert_eq!(delete(&s, "/api/jobs/abc").0, 400);
    // The same sweep asked again is a new job (a cancelled one is never handed out), and a
    // small sweep queued behind the cancelled one runs (only one sweep runs at a time).
    let (status, again) = post_json(&s, &pruning, r#"{"episodes": 100, "seed": 5}"#);
    assert_eq!(status, 202);
    let again = again["id"].as_u64().unwrap();
    assert_ne!(again, id);
    assert_eq!(delete(&s, &format!("/api/jobs/{again}")).0, 202);
    let (_, small) = post_json(&s, &pruning, r#"{"episodes": 1, "seed": 5, "ks": [0]}"#);
    let small = small["id"].as_u64().unwrap();
    wait_for("the small sweep done", Duration::from_secs(120), || job(&s, small)["status"] == "done");
    assert_eq!(job(&s, id)["status"], "cancelled", "a cancelled job stays cancelled");
}

#[test]
fn batch_explain_over_its_limits_is_refused_with_413() {
    let _one_at_a_time = heavy();
    let s = launch(&["--max-batch-states", "1300"]);
    let path = format!("/api/models/{PROTO}/explain");
    let states = |n: usize| format!("{{\"states\": [{}]}}", vec!["[1,0,0.5]"; n].join(","));
    let (status, v) = post_json(&s, &path, &states(1301));
    assert_eq!(status, 413, "{v}");
    let msg = v["error"].as_str().unwrap();
    assert!(
        msg.contains("1301 entries") && msg.contains("limit is 1300") && msg.contains("--max-batch-states"),
        "{msg}"
    );
    // 1300 states of 30 prototypes answer ~8.3 MB: over the 8 MiB answer cap.
    let (status, v) = post_json(&s, &path, &states(1300));
    assert_eq!(status, 413, "{v}");
    assert!(v["error"].as_str().unwrap().contains("over 8 MiB"), "{v}");
    // `top` makes the same states fit.
    let (status, v) =
        post_json(&s, &path, &format!("{{\"states\": [{}], \"top\": 2}}", vec!["[1,0,0.5]"; 1300].join(",")));
    assert_eq!(status, 200);
    assert_eq!(v.as_array().unwrap().len(), 1300);
    // (A body over 1 MiB gets 413 before it is parsed: api.rs's malformed-input battery.)
    assert_eq!(heavy_metric(&s, "started", "batch_explain"), 2.0);
}

#[test]
fn a_reloaded_model_drops_its_cached_results() {
    let _one_at_a_time = heavy();
    let models = fixture_dir();
    let file = models.path().join(format!("{PROTO}.safetensors"));
    let s = Server::launch(Launch { models, ..Default::default() });
    let get = |path: &str| http().get(&format!("{}{path}", s.url)).call().unwrap().status().as_u16();
    assert_eq!(get(&fidelity_path(1, 0)), 200);
    assert_eq!(get(&format!("/api/models/{PROTO}/prototypes/0/state.png")), 200);
    assert_eq!(metric(&s, "protosac_cache_entries{cache=\"fidelity\"}"), 1.0);
    assert_eq!(metric(&s, "protosac_cache_entries{cache=\"state_png\"}"), 1.0);
    // The same request again is served from the cache.
    assert_eq!(get(&fidelity_path(1, 0)), 200);
    assert_eq!(heavy_metric(&s, "started", "fidelity"), 1.0);

    // A new version of the file (same bytes, a new mtime: a changed stamp reloads it).
    std::fs::copy(fixtures().join(format!("{PROTO}.safetensors")), &file).unwrap();
    let f = std::fs::File::options().write(true).open(&file).unwrap();
    f.set_modified(std::time::SystemTime::now() + Duration::from_secs(5)).unwrap();
    drop(f);
    let version = || {
        let text = http()
            .get(&format!("{}/api/models/{PROTO}", s.url))
            .call()
            .unwrap()
            .body_mut()
            .read_to_string()
            .unwrap();
        serde_json::from_str::<serde_json::Value>(&text).unwrap()["version"].as_u64().unwrap()
    };
    wait_for("version 2 loaded", Duration::from_secs(30), || version() == 2);
    assert_eq!(metric(&s, "protosac_cache_entries{cache=\"fidelity\"}"), 0.0);
    assert_eq!(metric(&s, "protosac_cache_entries{cache=\"state_png\"}"), 0.0);
    // Version 2 computes its own report.
    assert_eq!(get(&fidelity_path(1, 0)), 200);
    assert_eq!(heavy_metric(&s, "started", "fidelity"), 2.0);
    assert_eq!(metric(&s, "protosac_cache_entries{cache=\"fidelity\"}"), 1.0);
}
