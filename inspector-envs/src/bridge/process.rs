//! Supervision of one worker process: spawning it with piped stdio, a reader thread per pipe,
//! one request at a time with a deadline, and the death certificate (exit status, stderr tail)
//! that every later request returns once the worker has crashed, hung or exited.

use std::io::{Read, Write};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use super::options::{venv_dir, without_build_shim, BridgeOptions};
use super::wire::{frame, Reply};
use super::{bridge_err, PIP_REQUIREMENT};
use crate::EnvError;

/// How much of the worker's stderr is kept (the traceback is at the end).
const STDERR_TAIL: usize = 16 * 1024;

/// One worker process and its pipes.
pub(super) struct Worker {
    env: String,
    child: Child,
    stdin: Option<ChildStdin>,
    replies: Receiver<Option<Vec<u8>>>,
    stderr: Arc<Mutex<String>>,
    stderr_done: Arc<AtomicBool>,
    timeout: Duration,
    /// Set once the worker is gone: every later request fails with this.
    dead: Option<String>,
}

impl Worker {
    pub(super) fn spawn(env: &str, opts: &BridgeOptions) -> Result<Self, EnvError> {
        if !opts.script.is_file() {
            return Err(bridge_err(
                env,
                format!("worker script {} not found (set PROTOSAC_GYM_WORKER)", opts.script.display()),
            ));
        }
        if !opts.python.exists() {
            return Err(bridge_err(
                env,
                format!(
                    "Python {} not found: the bridge runs Gymnasium in the managed venv. Run \
                     `make setup` (creates {} with {PIP_REQUIREMENT}) or set PROTOSAC_VENV / \
                     PROTOSAC_GYM_PYTHON",
                    opts.python.display(),
                    venv_dir().display()
                ),
            ));
        }
        let mut cmd = Command::new(&opts.python);
        without_build_shim(&mut cmd);
        let mut child = cmd
            .arg("-u")
            .arg(&opts.script)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| bridge_err(env, format!("cannot start {}: {e}", opts.python.display())))?;
        let stdin = child.stdin.take();
        let (Some(stdout), Some(stderr_pipe)) = (child.stdout.take(), child.stderr.take()) else {
            let _ = child.kill();
            return Err(bridge_err(env, "the worker's stdout/stderr pipes were not opened"));
        };
        let stderr = Arc::new(Mutex::new(String::new()));
        let stderr_done = Arc::new(AtomicBool::new(false));
        let readers = spawn_reply_reader(stdout).and_then(|replies| {
            spawn_stderr_reader(stderr_pipe, stderr.clone(), stderr_done.clone()).map(|()| replies)
        });
        let replies = match readers {
            Ok(r) => r,
            Err(e) => {
                let _ = child.kill();
                let _ = child.wait();
                return Err(bridge_err(env, e));
            }
        };
        Ok(Self {
            env: env.to_string(),
            child,
            stdin,
            replies,
            stderr,
            stderr_done,
            timeout: opts.timeout,
            dead: None,
        })
    }

    pub(super) fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Whether the worker has failed for good.
    pub(super) fn is_dead(&self) -> bool {
        self.dead.is_some()
    }

    fn stderr_tail(&self) -> String {
        let b = self.stderr.lock().unwrap_or_else(|p| p.into_inner());
        let s = b.trim_end();
        let start = s.len().saturating_sub(4000);
        let start = (start..=s.len()).find(|&i| s.is_char_boundary(i)).unwrap_or(s.len());
        s[start..].to_string()
    }

    /// Marks the worker dead with `why` plus its exit status and stderr tail, kills it.
    fn fail(&mut self, why: String, kill: bool) -> EnvError {
        if kill {
            let _ = self.child.kill();
        }
        // Deadlines, not delays: a dead process is reaped and its stderr drained within
        // milliseconds; the margins are for a loaded machine, so the message keeps the exit
        // status and the traceback there too.
        let deadline = Instant::now() + Duration::from_secs(5);
        let status = loop {
            match self.child.try_wait() {
                Ok(Some(s)) => break Some(s),
                Ok(None) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(5)),
                _ => break None,
            }
        };
        // Let the stderr reader drain what the process wrote before it went.
        let deadline = Instant::now() + Duration::from_secs(5);
        while !self.stderr_done.load(Ordering::SeqCst) && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(5));
        }
        let status = status.map(|s| format!(" ({s})")).unwrap_or_default();
        let tail = self.stderr_tail();
        let tail = if tail.is_empty() {
            "\n(the worker wrote nothing to stderr)".to_string()
        } else {
            format!("\nPython stderr (last lines):\n{tail}")
        };
        let msg = format!("worker (pid {}) {why}{status}{tail}", self.pid());
        self.dead = Some(msg.clone());
        bridge_err(&self.env, msg)
    }

    /// Sends one request and waits for its answer: `Ok(payload)` or the worker's own error
    /// (`Err((kind, text))`, worker still alive); a dead, crashed or silent worker is an
    /// `EnvError` (the outer `Err`).
    #[allow(clippy::type_complexity)]
    pub(super) fn request(
        &mut self,
        what: &str,
        body: &[u8],
    ) -> Result<Result<Vec<u8>, (u8, String)>, EnvError> {
        if let Some(d) = &self.dead {
            return Err(bridge_err(&self.env, format!("worker is gone: {d}")));
        }
        let sent = match self.stdin.as_mut() {
            Some(s) => s.write_all(&frame(body)).and_then(|_| s.flush()),
            None => Err(std::io::Error::other("stdin closed")),
        };
        if let Err(e) = sent {
            return Err(self.fail(format!("exited before `{what}` could be sent ({e})"), false));
        }
        match self.replies.recv_timeout(self.timeout) {
            Ok(Some(reply)) => match Reply::decode(&reply) {
                Reply::Payload(p) => Ok(Ok(p)),
                Reply::WorkerError { kind, text } => Ok(Err((kind, text))),
                Reply::Malformed => Err(self.fail(format!("sent a malformed reply to `{what}`"), true)),
            },
            Ok(None) | Err(RecvTimeoutError::Disconnected) => {
                Err(self.fail(format!("exited while answering `{what}`"), false))
            }
            Err(RecvTimeoutError::Timeout) => Err(self.fail(
                format!(
                    "did not answer `{what}` within {:.1} s (PROTOSAC_GYM_TIMEOUT_S) and was killed",
                    self.timeout.as_secs_f64()
                ),
                true,
            )),
        }
    }
}

/// Reads length-prefixed reply frames off the worker's stdout; `None` marks the pipe's end.
fn spawn_reply_reader(mut stdout: impl Read + Send + 'static) -> Result<Receiver<Option<Vec<u8>>>, String> {
    let (tx, replies) = mpsc::channel();
    std::thread::Builder::new()
        .name("gym-bridge-stdout".into())
        .spawn(move || loop {
            let mut head = [0u8; 4];
            if stdout.read_exact(&mut head).is_err() {
                let _ = tx.send(None);
                return;
            }
            let mut body = vec![0u8; u32::from_le_bytes(head) as usize];
            if stdout.read_exact(&mut body).is_err() || tx.send(Some(body)).is_err() {
                let _ = tx.send(None);
                return;
            }
        })
        .map_err(|e| format!("cannot start reader thread: {e}"))?;
    Ok(replies)
}

/// Keeps the last [`STDERR_TAIL`] bytes of the worker's stderr in `buf`; sets `done` at EOF.
fn spawn_stderr_reader(
    mut pipe: impl Read + Send + 'static,
    buf: Arc<Mutex<String>>,
    done: Arc<AtomicBool>,
) -> Result<(), String> {
    std::thread::Builder::new()
        .name("gym-bridge-stderr".into())
        .spawn(move || {
            let mut chunk = [0u8; 4096];
            loop {
                match pipe.read(&mut chunk) {
                    Ok(0) | Err(_) => break,
                    Ok(n) => {
                        let mut b = buf.lock().unwrap_or_else(|p| p.into_inner());
                        b.push_str(&String::from_utf8_lossy(&chunk[..n]));
                        if b.len() > 2 * STDERR_TAIL {
                            let mut cut = b.len() - STDERR_TAIL;
                            while !b.is_char_boundary(cut) {
                                cut += 1;
                            }
                            b.drain(..cut);
                        }
                    }
                }
            }
            done.store(true, Ordering::SeqCst);
        })
        .map(|_| ())
        .map_err(|e| format!("cannot start stderr thread: {e}"))
}

impl Drop for Worker {
    fn drop(&mut self) {
        drop(self.stdin.take()); // the worker exits on EOF
        let deadline = Instant::now() + Duration::from_millis(300);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
