//! The server under hostile clients, against the real `protosac-serve` (issue 19): slow-header
//! clients cut off, the connection bound and running out of descriptors with `/healthz` still
//! answering, SIGTERM with half-sent requests, the Host check without a token, the token from
//! the environment or a file, a lowercase `bearer`, `/readyz` behind the token, the JSON error
//! of every answer (hyper's own 431 included), `/metrics` route labels and two files mapping to
//! one model id. No timed assertions beyond generous bounds.

use crate::common::{fixture_dir, heavy, http, Launch, Server};
use std::io::{ErrorKind, Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

fn addr(s: &Server) -> String {
    s.url.trim_start_matches("http://").to_string()
}

/// Sends `request` on a fresh connection and reads to EOF: (status, body).
fn raw(s: &Server, request: &[u8]) -> (u16, String) {
    let mut c = TcpStream::connect(addr(s)).unwrap();
    c.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    // A server may answer (and close) before it has read all of a large request.
    let _ = c.write_all(request);
    let mut out = Vec::new();
    let _ = c.read_to_end(&mut out);
    let text = String::from_utf8_lossy(&out).into_owned();
    let status = text.split(' ').nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    let body = text.split_once("\r\n\r\n").map(|(_, b)| b.to_string()).unwrap_or_default();
    (status, body)
}

fn get_req(path: &str, host: &str, extra: &str) -> Vec<u8> {
    format!("GET {path} HTTP/1.1\r\nHost: {host}\r\n{extra}Connection: close\r\n\r\n").into_bytes()
}

/// The `error` of a JSON error body.
fn error_of(body: &str) -> String {
    let v: serde_json::Value =
        serde_json::from_str(body).unwrap_or_else(|e| panic!("not JSON ({e}): {body:?}"));
    v["error"].as_str().unwrap_or_else(|| panic!("no error: {body}")).to_string()
}

/// Connections that have sent the start of a request head and nothing more.
fn slow_clients(s: &Server, n: usize) -> Vec<TcpStream> {
    (0..n)
        .map(|_| {
            let mut c = TcpStream::connect(addr(s)).unwrap();
            c.write_all(b"GET /healthz HTTP/1.1\r\nHo").unwrap();
            c.set_nonblocking(true).unwrap();
            c
        })
        .collect()
}

/// Whether the server has closed `c` (EOF, a reset, or an answer it then closes after).
fn closed(mut c: &TcpStream) -> bool {
    let mut buf = [0u8; 512];
    match c.read(&mut buf) {
        Ok(_) => true,
        Err(e) if e.kind() == ErrorKind::WouldBlock => false,
        Err(_) => true,
    }
}

fn serve(args: &[&str]) -> Server {
    Server::launch(Launch { models: fixture_dir(), args, ..Default::default() })
}

#[test]
fn slow_header_clients_are_cut_off_after_the_header_timeout() {
    let _g = heavy();
    let s = serve(&["--header-timeout-secs", "1"]);
    let mut clients = slow_clients(&s, 20);
    // Half of them trickle a byte every 200 ms, as a slowloris does; none finishes its head.
    let deadline = Instant::now() + Duration::from_secs(3); // 3 × the timeout
    while Instant::now() < deadline && !clients.iter().all(closed) {
        for c in clients.iter_mut().step_by(2) {
            let _ = c.write_all(b"x");
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    let open = clients.iter().filter(|c| !closed(c)).count();
    assert_eq!(open, 0, "{open} of 20 slow clients still connected after 3 s (header timeout 1 s)");
    assert_eq!(http().get(&format!("{}/healthz", s.url)).call().unwrap().status().as_u16(), 200);
}

#[test]
fn running_out_of_descriptors_closes_idle_connections_and_healthz_answers() {
    let _g = heavy();
    // The issue's case: 48 descriptors, more slow sockets than fit.
    let s = Server::launch(Launch {
        models: fixture_dir(),
        args: &["--header-timeout-secs", "60"],
        fd_limit: Some(48),
        ..Default::default()
    });
    let _clients = slow_clients(&s, 60);
    std::thread::sleep(Duration::from_millis(300));
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(15)))
        .build()
        .into();
    let res = agent.get(&format!("{}/healthz", s.url)).call();
    assert_eq!(res.map(|r| r.status().as_u16()).ok(), Some(200), "{}", s.log());
}

#[test]
fn beyond_max_connections_the_oldest_idle_connection_is_closed() {
    let _g = heavy();
    let s = serve(&["--max-connections", "4", "--header-timeout-secs", "60"]);
    let clients = slow_clients(&s, 10);
    assert_eq!(http().get(&format!("{}/healthz", s.url)).call().unwrap().status().as_u16(), 200);
    let deadline = Instant::now() + Duration::from_secs(5);
    let mut n_closed = 0;
    while Instant::now() < deadline {
        n_closed = clients.iter().filter(|c| closed(c)).count();
        if n_closed >= 7 {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    // 10 slow sockets and the /healthz request through a bound of 4: at least 7 were closed.
    assert!(n_closed >= 7, "only {n_closed} of 10 idle connections closed under --max-connections 4");
}

#[test]
fn sigterm_with_half_sent_requests_exits_within_the_grace_period() {
    let _g = heavy();
    let mut s = serve(&["--shutdown-grace-secs", "1"]);
    let _head = slow_clients(&s, 1);
    let mut body = TcpStream::connect(addr(&s)).unwrap();
    body.write_all(
        b"POST /api/models/pendulum-protosac-seed0/explain HTTP/1.1\r\nHost: localhost\r\n\
          Content-Type: application/json\r\nContent-Length: 1000\r\n\r\n{\"states\": [[",
    )
    .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let pid = s.process().child.id().to_string();
    assert!(std::process::Command::new("kill").args(["-TERM", &pid]).status().unwrap().success());
    // Grace 1 s; 10 s is far beyond it (the unbounded drain never exited).
    let status = s
        .process()
        .wait_exit("protosac-serve after SIGTERM with half-sent requests", Duration::from_secs(10));
    assert!(status.success(), "{status}");
}

#[test]
fn without_a_token_only_local_host_headers_are_answered() {
    let _g = heavy();
    let s = serve(&["--allow-host", "inspector.lab"]);
    let port = addr(&s).rsplit(':').next().unwrap().to_string();
    for host in
        ["localhost", &format!("localhost:{port}"), &format!("127.0.0.1:{port}"), "[::1]", "inspector.lab"]
    {
        let (status, body) = raw(&s, &get_req("/api/models", host, ""));
        assert_eq!(status, 200, "Host {host}: {body}");
    }
    for host in ["evil.example", "evil.example:8080", "localhost.evil.example", "192.168.1.7"] {
        let (status, body) = raw(&s, &get_req("/api/models", host, ""));
        assert_eq!(status, 403, "Host {host}: {body}");
        assert!(error_of(&body).contains("--allow-host"), "{body}");
    }
    drop(s);
    // --allow-remote answers any Host; a token does too (a rebound page cannot know it).
    let s = serve(&["--allow-remote"]);
    assert_eq!(raw(&s, &get_req("/healthz", "evil.example", "")).0, 200);
    drop(s);
    let s = Server::launch(Launch {
        models: fixture_dir(),
        args: &["--token", "t0k"],
        token: Some("t0k"),
        ..Default::default()
    });
    assert_eq!(raw(&s, &get_req("/api/models", "evil.example", "Authorization: Bearer t0k\r\n")).0, 200);
}

#[test]
fn the_token_comes_from_the_environment_or_a_file_and_the_scheme_is_case_insensitive() {
    let _g = heavy();
    let s = Server::launch(Launch {
        models: fixture_dir(),
        env: &[("PROTOSAC_TOKEN", "from-env")],
        token: Some("from-env"),
        ..Default::default()
    });
    assert_eq!(raw(&s, &get_req("/api/models", "localhost", "")).0, 401);
    for scheme in ["Bearer", "bearer", "BEARER"] {
        let (status, body) =
            raw(&s, &get_req("/api/models", "localhost", &format!("Authorization: {scheme} from-env\r\n")));
        assert_eq!(status, 200, "{scheme}: {body}");
    }
    // /readyz names files: behind the token; the probes' /healthz stays open.
    assert_eq!(raw(&s, &get_req("/readyz", "localhost", "")).0, 401);
    assert_eq!(raw(&s, &get_req("/readyz", "localhost", "Authorization: bearer from-env\r\n")).0, 200);
    assert_eq!(raw(&s, &get_req("/healthz", "localhost", "")).0, 200);
    drop(s);

    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("token");
    std::fs::write(&file, "from-file\n").unwrap();
    let s = Server::launch(Launch {
        models: fixture_dir(),
        args: &["--token-file", file.to_str().unwrap()],
        token: Some("from-file"),
        ..Default::default()
    });
    assert_eq!(raw(&s, &get_req("/api/models", "localhost", "Authorization: Bearer from-file\r\n")).0, 200);
    assert_eq!(raw(&s, &get_req("/api/models", "localhost", "Authorization: Bearer from-env\r\n")).0, 401);
    assert!(!s.log().contains("from-file"), "the token must not be logged: {}", s.log());
}

#[test]
fn every_error_is_json_even_hypers_own() {
    let _g = heavy();
    let s = serve(&[]);
    // A path segment that is not UTF-8 once percent-decoded (axum's plain-text rejection).
    let (status, body) = raw(&s, &get_req("/api/models/%FF", "localhost", ""));
    assert_eq!(status, 400, "{body}");
    assert!(error_of(&body).contains("UTF-8"), "{body}");
    // A long URI: ours (8 KiB).
    let long = format!("/explain?state={}", "1,".repeat(10_000));
    let (status, body) = raw(&s, &get_req(&long, "localhost", ""));
    assert_eq!(status, 414, "{body}");
    assert!(error_of(&body).contains("limit"), "{body}");
    // hyper's own 431s: a head over 64 KiB, and more than 100 header fields.
    let big = format!("X-Big: {}\r\n", "a".repeat(70_000));
    let many: String = (0..150).map(|i| format!("X-H{i}: v\r\n")).collect();
    for extra in [big, many] {
        let (status, body) = raw(&s, &get_req("/healthz", "localhost", &extra));
        assert_eq!(status, 431, "{body}");
        assert!(error_of(&body).contains("64 KiB"), "{body}");
    }
    // A request line hyper cannot parse.
    let (status, body) = raw(&s, b"GET / HTTP/1.1 junk\r\nHost: localhost\r\n\r\n");
    assert_eq!(status, 400, "{body}");
    error_of(&body);
}

#[test]
fn metrics_count_401_and_414_under_their_route() {
    let _g = heavy();
    let s = Server::launch(Launch {
        models: fixture_dir(),
        args: &["--token", "m"],
        token: Some("m"),
        ..Default::default()
    });
    assert_eq!(raw(&s, &get_req("/api/models/pendulum-protosac-seed0", "localhost", "")).0, 401);
    let long = format!("/explain?state={}", "1,".repeat(5_000));
    assert_eq!(raw(&s, &get_req(&long, "localhost", "")).0, 414);
    let (status, metrics) = raw(&s, &get_req("/metrics", "localhost", ""));
    assert_eq!(status, 200);
    for line in [
        r#"protosac_http_requests_total{route="/api/models/{id}",status="401"} 1"#,
        r#"protosac_http_requests_total{route="/explain",status="414"} 1"#,
    ] {
        assert!(metrics.contains(line), "missing `{line}` in:\n{metrics}");
    }
    assert!(!metrics.contains(r#"route="unmatched",status="401""#), "{metrics}");
}

#[test]
fn two_files_with_one_model_id_are_reported_not_dropped() {
    let _g = heavy();
    let models = tempfile::tempdir().unwrap();
    let proto = crate::common::fixtures().join("pendulum-protosac-seed0.safetensors");
    std::fs::create_dir(models.path().join("run")).unwrap();
    std::fs::copy(&proto, models.path().join("run/agent.safetensors")).unwrap();
    std::fs::copy(&proto, models.path().join("run:agent.safetensors")).unwrap();
    let s = Server::launch(Launch { models, ..Default::default() });
    let (status, body) = raw(&s, &get_req("/readyz", "localhost", ""));
    assert_eq!(status, 200);
    let v: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert_eq!(v["models"], 1, "{v}");
    let failures = v["failures"].as_array().unwrap();
    assert_eq!(failures.len(), 1, "{v}");
    let err = failures[0]["error"].as_str().unwrap();
    assert!(err.contains("run:agent") && err.contains("rename"), "{err}");
    assert!(!body.contains(&*s.url) && !body.contains("/tmp/"), "absolute path in /readyz: {body}");
}
