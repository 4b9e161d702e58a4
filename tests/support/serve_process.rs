//! A real `protosac-serve` for integration tests, shared by the cli and server test binaries
//! (each includes this file with `#[path]`). It binds `127.0.0.1:0` and the test reads the bound
//! address from the server's `serving … on http://ADDR/` line, so no port number is ever guessed
//! and reused; stderr is drained for the process's lifetime into a log the test can show.

// Each test binary uses its part of this file.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

/// A running server, killed when dropped (also when the test panics).
pub struct ServeProcess {
    pub child: Child,
    /// `http://127.0.0.1:PORT`
    pub url: String,
    log: Arc<Mutex<String>>,
}

impl Drop for ServeProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl ServeProcess {
    /// Starts `cmd` (a `protosac-serve` command line with `--addr 127.0.0.1:0`) and returns once
    /// it has printed its address.
    pub fn spawn(mut cmd: Command) -> ServeProcess {
        let mut child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start protosac-serve");
        let stderr = child.stderr.take().expect("stderr");
        let log = Arc::new(Mutex::new(String::new()));
        let (tx, rx) = mpsc::channel();
        let sink = log.clone();
        // Keeps draining stderr for the server's lifetime, so it never blocks on a full pipe.
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if let Some(url) = served_url(&line) {
                    let _ = tx.send(url);
                }
                let mut log = sink.lock().unwrap_or_else(|p| p.into_inner());
                log.push_str(&line);
                log.push('\n');
            }
        });
        let mut server = ServeProcess { child, url: String::new(), log };
        match rx.recv_timeout(Duration::from_secs(120)) {
            Ok(url) => server.url = url,
            Err(_) => panic!("protosac-serve did not print its address in 120 s; stderr:\n{}", server.log()),
        }
        server
    }

    /// `url` + `path`.
    pub fn at(&self, path: &str) -> String {
        format!("{}{path}", self.url)
    }

    /// What the server wrote to stderr so far.
    pub fn log(&self) -> String {
        self.log.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// Waits until `/readyz` answers 200 (`status_of` does one GET), failing if the server exits
    /// first or after 120 s.
    pub fn wait_ready(&mut self, status_of: impl Fn(&str) -> Option<u16>) {
        let deadline = Instant::now() + Duration::from_secs(120);
        let readyz = self.at("/readyz");
        loop {
            if let Ok(Some(status)) = self.child.try_wait() {
                panic!("protosac-serve exited ({status}) before it was ready; stderr:\n{}", self.log());
            }
            if status_of(&readyz) == Some(200) {
                return;
            }
            assert!(
                Instant::now() < deadline,
                "{} never answered /readyz with 200 in 120 s; stderr:\n{}",
                self.url,
                self.log()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Waits for the server to exit on its own, failing after `deadline`.
    pub fn wait_exit(&mut self, what: &str, deadline: Duration) -> ExitStatus {
        wait_exit(&mut self.child, what, deadline)
    }
}

/// Waits for `child` to exit on its own, failing after `deadline`.
pub fn wait_exit(child: &mut Child, what: &str, deadline: Duration) -> ExitStatus {
    let t = Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        assert!(t.elapsed() < deadline, "{what}: did not exit within {deadline:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// `serving 2 model(s) from DIR on http://127.0.0.1:PORT/ (…)` → `http://127.0.0.1:PORT`.
fn served_url(line: &str) -> Option<String> {
    let rest = &line[line.find(" on http://")? + 4..];
    let end = rest.find(' ').unwrap_or(rest.len());
    Some(rest[..end].trim_end_matches('/').to_string())
}
