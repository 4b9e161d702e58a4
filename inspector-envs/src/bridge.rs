//! The Gymnasium bridge: any Gymnasium 1.4.0 environment with Box spaces, run in a Python
//! worker process (`scripts/gym_worker.py`, run by the managed venv's python) and driven over
//! a length-prefixed binary protocol on its stdin/stdout. The protocol, the failure handling
//! and the `set_state` approximations are described in `docs/gym-bridge.md`.
//!
//! - [`GymBridge`] owns one worker with K env copies and steps them as a batch
//!   (`reset`/`step` over all copies, or over chosen indices).
//! - [`GymEnv`] is one copy behind the [`Env`] trait; [`crate::make_env`] returns it for ids
//!   that are not native (and for `gym:ID`). Handles for the same id share one worker per
//!   process (each is a copy in it), so an evaluation with 30 env copies starts one Python
//!   process, not 30.
//!
//! Failures: every request waits at most [`BridgeOptions::timeout`] (30 s by default,
//! `PROTOSAC_GYM_TIMEOUT_S`); a worker that raises answers with its traceback (the worker
//! stays usable); one that exits, crashes or does not answer in time is killed and marked dead,
//! and every later request fails with the same message, which carries the tail of its stderr
//! (the Python traceback). The fallible calls return [`EnvError::Bridge`]. `Env::reset` and
//! `Env::step` have no error channel, so a [`GymEnv`] panics there with that message (never
//! hangs, never returns made-up observations); callers that want a `Result` use
//! [`GymEnv::try_step`] / [`GymEnv::try_reset`] or [`GymBridge`] directly.

use std::collections::HashMap;
use std::io::{Read, Write};
use std::path::PathBuf;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex, MutexGuard, OnceLock, Weak};
use std::time::{Duration, Instant};

use crate::render::RgbImage;
use crate::{BoxSpace, Env, EnvError, Step};

/// `make_env("gym:ID")` runs `ID` through the bridge even where a native port exists.
pub const FORCE_PREFIX: &str = "gym:";
/// The Python packages the bridge needs, as the setup installs them.
pub const PIP_REQUIREMENT: &str = "gymnasium[mujoco,box2d]==1.4.0";
const TORCH_VERSION: &str = "2.13.0";
const DEFAULT_TIMEOUT_S: f64 = 30.0;
const STDERR_TAIL: usize = 16 * 1024;

const OP_HELLO: u8 = 1;
const OP_RESET: u8 = 2;
const OP_STEP: u8 = 3;
const OP_RENDER: u8 = 4;
const OP_SET_STATE: u8 = 5;
const OP_STATE_FROM_OBS: u8 = 6;
const OP_RENDER_STATE: u8 = 7;
const OP_ADD: u8 = 8;
const OP_REMOVE: u8 = 9;
const OP_DEBUG: u8 = 250;

const ERR_EXCEPTION: u8 = 0;
const ERR_MISSING_PACKAGE: u8 = 1;
const ERR_UNKNOWN_ENV: u8 = 2;
const ERR_UNSUPPORTED: u8 = 4;

/// The managed venv: `PROTOSAC_VENV`, else `~/.cache/protosac/torch-2.13.0` (what
/// `scripts/setup-venv.sh` creates and prints).
pub fn venv_dir() -> PathBuf {
    if let Some(v) = std::env::var_os("PROTOSAC_VENV").filter(|v| !v.is_empty()) {
        return PathBuf::from(v);
    }
    let home = std::env::var_os("HOME").map(PathBuf::from).unwrap_or_else(|| PathBuf::from("/root"));
    home.join(".cache/protosac").join(format!("torch-{TORCH_VERSION}"))
}

/// Where the worker script is: `PROTOSAC_GYM_WORKER`, else `scripts/gym_worker.py` of this
/// source tree (fixed at build time).
pub fn default_worker_script() -> PathBuf {
    if let Some(p) = std::env::var_os("PROTOSAC_GYM_WORKER").filter(|v| !v.is_empty()) {
        return PathBuf::from(p);
    }
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../scripts/gym_worker.py"))
}

/// Removes the build-time shim (`scripts/pyshim`, which `.cargo/config.toml` puts on
/// PYTHONPATH so that torch-sys's build finds the managed venv) from a worker's PYTHONPATH:
/// it would mix the managed venv's packages into whatever interpreter runs the worker, and
/// hide a package that interpreter lacks. Any other PYTHONPATH entry of the user's stays.
pub fn without_build_shim(cmd: &mut Command) {
    let Some(path) = std::env::var_os("PYTHONPATH") else { return };
    let is_shim =
        |p: &PathBuf| p.file_name().is_some_and(|n| n == "pyshim") && p.join("sitecustomize.py").is_file();
    let kept: Vec<PathBuf> = std::env::split_paths(&path).filter(|p| !is_shim(p)).collect();
    match std::env::join_paths(&kept) {
        Ok(joined) if !kept.is_empty() => {
            cmd.env("PYTHONPATH", joined);
        }
        _ => {
            cmd.env_remove("PYTHONPATH");
        }
    }
}

/// How to start a worker.
#[derive(Clone, Debug)]
pub struct BridgeOptions {
    /// The interpreter: `PROTOSAC_GYM_PYTHON`, else the venv's `bin/python`.
    pub python: PathBuf,
    pub script: PathBuf,
    /// The longest wait for any one answer (start-up included) before the worker is killed.
    pub timeout: Duration,
}

impl Default for BridgeOptions {
    fn default() -> Self {
        let python = std::env::var_os("PROTOSAC_GYM_PYTHON")
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
            .unwrap_or_else(|| venv_dir().join("bin/python"));
        let secs = std::env::var("PROTOSAC_GYM_TIMEOUT_S")
            .ok()
            .and_then(|s| s.parse::<f64>().ok())
            .filter(|s| s.is_finite() && *s > 0.0)
            .unwrap_or(DEFAULT_TIMEOUT_S);
        Self { python, script: default_worker_script(), timeout: Duration::from_secs_f64(secs) }
    }
}

/// What the worker reports about its env.
#[derive(Clone, Debug)]
pub struct EnvInfo {
    /// Gymnasium's spec id.
    pub id: String,
    /// The observation's shape (`[96, 96, 3]` for CarRacing); observations travel flattened.
    pub obs_shape: Vec<usize>,
    pub observation_space: BoxSpace,
    pub action_space: BoxSpace,
    /// The registry's `max_episode_steps` (Gymnasium's TimeLimit truncates there).
    pub max_episode_steps: Option<usize>,
    /// Names of the physical state [`GymBridge::set_state`] takes.
    pub state_names: &'static [&'static str],
    pub set_state_supported: bool,
    /// How exactly `set_state` restores a state (see docs/gym-bridge.md).
    pub set_state_note: String,
    /// Gymnasium and Python versions of the worker.
    pub versions: String,
}

impl EnvInfo {
    /// True when observations are RGB images (H × W × 3), which render as themselves.
    pub fn is_image(&self) -> bool {
        self.obs_shape.len() == 3 && self.obs_shape[2] == 3
    }
}

fn bridge_err(env: &str, message: impl Into<String>) -> EnvError {
    EnvError::Bridge { env: env.to_string(), message: message.into() }
}

/// One worker process and its pipes.
struct Worker {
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
    fn spawn(env: &str, opts: &BridgeOptions) -> Result<Self, EnvError> {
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
        let mut stdout = child.stdout.take().expect("piped stdout");
        let mut stderr_pipe = child.stderr.take().expect("piped stderr");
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
            .map_err(|e| bridge_err(env, format!("cannot start reader thread: {e}")))?;
        let stderr = Arc::new(Mutex::new(String::new()));
        let stderr_done = Arc::new(AtomicBool::new(false));
        let (buf, done) = (stderr.clone(), stderr_done.clone());
        std::thread::Builder::new()
            .name("gym-bridge-stderr".into())
            .spawn(move || {
                let mut chunk = [0u8; 4096];
                loop {
                    match stderr_pipe.read(&mut chunk) {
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
            .map_err(|e| bridge_err(env, format!("cannot start stderr thread: {e}")))?;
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

    fn pid(&self) -> u32 {
        self.child.id()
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
        let deadline = Instant::now() + Duration::from_millis(1000);
        let status = loop {
            match self.child.try_wait() {
                Ok(Some(s)) => break Some(s),
                Ok(None) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(5)),
                _ => break None,
            }
        };
        // Let the stderr reader drain what the process wrote before it went.
        let deadline = Instant::now() + Duration::from_millis(500);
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
    fn request(&mut self, what: &str, body: &[u8]) -> Result<Result<Vec<u8>, (u8, String)>, EnvError> {
        if let Some(d) = &self.dead {
            return Err(bridge_err(&self.env, format!("worker is gone: {d}")));
        }
        let mut frame = Vec::with_capacity(4 + body.len());
        frame.extend_from_slice(&(body.len() as u32).to_le_bytes());
        frame.extend_from_slice(body);
        let sent = match self.stdin.as_mut() {
            Some(s) => s.write_all(&frame).and_then(|_| s.flush()),
            None => Err(std::io::Error::other("stdin closed")),
        };
        if let Err(e) = sent {
            return Err(self.fail(format!("exited before `{what}` could be sent ({e})"), false));
        }
        match self.replies.recv_timeout(self.timeout) {
            Ok(Some(reply)) => match reply.first() {
                Some(0) => Ok(Ok(reply[1..].to_vec())),
                Some(1) if reply.len() >= 2 => {
                    Ok(Err((reply[1], String::from_utf8_lossy(&reply[2..]).into_owned())))
                }
                _ => Err(self.fail(format!("sent a malformed reply to `{what}`"), true)),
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

/// Little-endian reader of a reply.
struct Rd<'a> {
    b: &'a [u8],
    env: &'a str,
}

impl<'a> Rd<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], EnvError> {
        if self.b.len() < n {
            return Err(bridge_err(self.env, "truncated reply from the worker"));
        }
        let (h, t) = self.b.split_at(n);
        self.b = t;
        Ok(h)
    }
    fn u32(&mut self) -> Result<u32, EnvError> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().unwrap()))
    }
    fn i64(&mut self) -> Result<i64, EnvError> {
        Ok(i64::from_le_bytes(self.take(8)?.try_into().unwrap()))
    }
    fn u8(&mut self) -> Result<u8, EnvError> {
        Ok(self.take(1)?[0])
    }
    fn string(&mut self) -> Result<String, EnvError> {
        let n = self.u32()? as usize;
        Ok(String::from_utf8_lossy(self.take(n)?).into_owned())
    }
    fn f32s(&mut self, n: usize) -> Result<Vec<f32>, EnvError> {
        Ok(self.take(4 * n)?.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect())
    }
    fn f64s(&mut self, n: usize) -> Result<Vec<f64>, EnvError> {
        Ok(self.take(8 * n)?.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect())
    }
    fn image(&mut self) -> Result<RgbImage, EnvError> {
        let h = self.u32()?;
        let w = self.u32()?;
        let data = self.take(h as usize * w as usize * 3)?.to_vec();
        Ok(RgbImage { width: w, height: h, data })
    }
}

fn put_u32(b: &mut Vec<u8>, x: u32) {
    b.extend_from_slice(&x.to_le_bytes());
}
fn put_f32s(b: &mut Vec<u8>, xs: &[f32]) {
    xs.iter().for_each(|x| b.extend_from_slice(&x.to_le_bytes()));
}
fn put_f64s(b: &mut Vec<u8>, xs: &[f64]) {
    xs.iter().for_each(|x| b.extend_from_slice(&x.to_le_bytes()));
}

/// One worker running K copies of a Gymnasium env, stepped as a batch.
pub struct GymBridge {
    worker: Worker,
    info: Arc<EnvInfo>,
    copies: Vec<u32>,
}

impl GymBridge {
    /// Starts a worker with `copies` copies of `id` (default [`BridgeOptions`]).
    pub fn spawn(id: &str, copies: usize) -> Result<Self, EnvError> {
        Self::spawn_with(id, copies, &BridgeOptions::default())
    }

    pub fn spawn_with(id: &str, copies: usize, opts: &BridgeOptions) -> Result<Self, EnvError> {
        if id.is_empty() {
            return Err(EnvError::UnknownEnv(id.to_string()));
        }
        let mut worker = Worker::spawn(id, opts)?;
        let mut body = vec![OP_HELLO];
        put_u32(&mut body, id.len() as u32);
        body.extend_from_slice(id.as_bytes());
        put_u32(&mut body, copies.max(1) as u32);
        let reply = match worker.request("hello", &body)? {
            Ok(r) => r,
            Err((kind, text)) => return Err(worker_error(id, kind, text, "make")),
        };
        let mut r = Rd { b: &reply, env: id };
        let _version = r.u32()?;
        let spec_id = r.string()?;
        let ndim = r.u32()? as usize;
        let obs_shape = (0..ndim).map(|_| r.u32().map(|d| d as usize)).collect::<Result<Vec<_>, _>>()?;
        let od: usize = obs_shape.iter().product();
        let (olo, ohi) = (r.f32s(od)?, r.f32s(od)?);
        let ad = r.u32()? as usize;
        let (alo, ahi) = (r.f32s(ad)?, r.f32s(ad)?);
        let mes = r.i64()?;
        let n_names = r.u32()? as usize;
        let names = (0..n_names).map(|_| r.string()).collect::<Result<Vec<_>, _>>()?;
        let set_state_supported = r.u8()? != 0;
        let set_state_note = r.string()?;
        let versions = r.string()?;
        let names: Vec<&'static str> = names.into_iter().map(|s| &*Box::leak(s.into_boxed_str())).collect();
        let info = EnvInfo {
            id: spec_id,
            obs_shape,
            // Unbounded Box dimensions (MuJoCo: ±inf) become ±f32::MAX, so the bounds stay
            // finite numbers in JSON checkpoint configs (serde_json writes inf as null).
            observation_space: BoxSpace::new(finite(olo), finite(ohi)),
            action_space: BoxSpace::new(alo, ahi),
            max_episode_steps: (mes >= 0).then_some(mes as usize),
            state_names: Box::leak(names.into_boxed_slice()),
            set_state_supported,
            set_state_note,
            versions,
        };
        Ok(Self { worker, info: Arc::new(info), copies: (0..copies.max(1) as u32).collect() })
    }

    pub fn info(&self) -> &EnvInfo {
        &self.info
    }
    /// The number of env copies [`GymBridge::reset`] and [`GymBridge::step`] drive.
    pub fn num_envs(&self) -> usize {
        self.copies.len()
    }
    /// The worker's process id.
    pub fn worker_pid(&self) -> u32 {
        self.worker.pid()
    }
    /// Whether the worker has failed for good.
    pub fn is_dead(&self) -> bool {
        self.worker.dead.is_some()
    }

    fn call(&mut self, what: &str, body: &[u8]) -> Result<Vec<u8>, EnvError> {
        match self.worker.request(what, body)? {
            Ok(r) => Ok(r),
            Err((kind, text)) => Err(worker_error(&self.info.id, kind, text, what)),
        }
    }

    /// Resets every copy; `seeds[i]` as Gymnasium's `reset(seed=...)`.
    pub fn reset(&mut self, seeds: &[Option<u64>]) -> Result<Vec<Vec<f32>>, EnvError> {
        let idx = self.copies.clone();
        if seeds.len() != idx.len() {
            return Err(bridge_err(&self.info.id, format!("{} seeds for {} copies", seeds.len(), idx.len())));
        }
        self.reset_indices(&idx, seeds)
    }

    /// Steps every copy with its action (env units); Gymnasium's TimeLimit sets `truncated`.
    pub fn step(&mut self, actions: &[Vec<f32>]) -> Result<Vec<Step>, EnvError> {
        let idx = self.copies.clone();
        self.step_indices(&idx, actions)
    }

    /// Resets the copies `indices`.
    pub fn reset_indices(
        &mut self,
        indices: &[u32],
        seeds: &[Option<u64>],
    ) -> Result<Vec<Vec<f32>>, EnvError> {
        let mut body = vec![OP_RESET];
        put_u32(&mut body, indices.len() as u32);
        for (&i, s) in indices.iter().zip(seeds) {
            put_u32(&mut body, i);
            body.push(s.is_some() as u8);
            body.extend_from_slice(&s.unwrap_or(0).to_le_bytes());
        }
        let reply = self.call("reset", &body)?;
        let od = self.info.observation_space.dim();
        let mut r = Rd { b: &reply, env: &self.info.id };
        (0..indices.len()).map(|_| r.f32s(od)).collect()
    }

    /// Steps the copies `indices`, one action each.
    pub fn step_indices(&mut self, indices: &[u32], actions: &[Vec<f32>]) -> Result<Vec<Step>, EnvError> {
        let ad = self.info.action_space.dim();
        if actions.len() != indices.len() {
            return Err(bridge_err(
                &self.info.id,
                format!("{} actions for {} copies", actions.len(), indices.len()),
            ));
        }
        let mut body = vec![OP_STEP];
        put_u32(&mut body, indices.len() as u32);
        indices.iter().for_each(|&i| put_u32(&mut body, i));
        for a in actions {
            if a.len() != ad {
                return Err(EnvError::ActionDim { env: self.info.id.clone(), got: a.len(), expected: ad });
            }
            put_f32s(&mut body, a);
        }
        let reply = self.call("step", &body)?;
        let (n, od) = (indices.len(), self.info.observation_space.dim());
        let mut r = Rd { b: &reply, env: &self.info.id };
        let obs = r.f32s(n * od)?;
        let rewards = r.f64s(n)?;
        let term = r.take(n)?.to_vec();
        let trunc = r.take(n)?.to_vec();
        Ok((0..n)
            .map(|k| Step {
                obs: obs[k * od..(k + 1) * od].to_vec(),
                reward: rewards[k],
                terminated: term[k] != 0,
                truncated: trunc[k] != 0,
            })
            .collect())
    }

    /// Copy `index`'s current frame (`render_mode="rgb_array"`).
    pub fn render(&mut self, index: u32) -> Result<RgbImage, EnvError> {
        let mut body = vec![OP_RENDER];
        put_u32(&mut body, index);
        let reply = self.call("render", &body)?;
        Rd { b: &reply, env: &self.info.id }.image()
    }

    /// Restores copy `index` to a physical state ([`EnvInfo::state_names`]) and returns its
    /// observation; the episode's step count restarts at 0.
    pub fn set_state(&mut self, index: u32, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        self.check_state(state)?;
        let mut body = vec![OP_SET_STATE];
        put_u32(&mut body, index);
        put_u32(&mut body, state.len() as u32);
        put_f64s(&mut body, state);
        let reply = self.call("set_state", &body)?;
        Rd { b: &reply, env: &self.info.id }.f32s(self.info.observation_space.dim())
    }

    /// The physical state behind an observation (approximate for MuJoCo, see the docs).
    pub fn state_from_obs(&mut self, obs: &[f32]) -> Result<Vec<f64>, EnvError> {
        let od = self.info.observation_space.dim();
        if obs.len() != od {
            return Err(EnvError::ObsDim { env: self.info.id.clone(), got: obs.len(), expected: od });
        }
        let mut body = vec![OP_STATE_FROM_OBS];
        put_u32(&mut body, obs.len() as u32);
        put_f32s(&mut body, obs);
        let reply = self.call("state_from_obs", &body)?;
        let mut r = Rd { b: &reply, env: &self.info.id };
        let n = r.u32()? as usize;
        r.f64s(n)
    }

    /// Renders a physical state in a scratch copy (no episode is disturbed).
    pub fn render_state(&mut self, state: &[f64]) -> Result<RgbImage, EnvError> {
        self.check_state(state)?;
        let mut body = vec![OP_RENDER_STATE];
        put_u32(&mut body, state.len() as u32);
        put_f64s(&mut body, state);
        let reply = self.call("render_state", &body)?;
        Rd { b: &reply, env: &self.info.id }.image()
    }

    /// Renders the state behind an observation; image observations are their own frame.
    pub fn render_obs(&mut self, obs: &[f32]) -> Result<RgbImage, EnvError> {
        let od = self.info.observation_space.dim();
        if obs.len() != od {
            return Err(EnvError::ObsDim { env: self.info.id.clone(), got: obs.len(), expected: od });
        }
        if self.info.is_image() {
            let s = &self.info.obs_shape;
            return Ok(RgbImage::from_frame(s[0], s[1], s[2], obs));
        }
        let state = self.state_from_obs(obs)?;
        self.render_state(&state)
    }

    fn check_state(&self, state: &[f64]) -> Result<(), EnvError> {
        let names = self.info.state_names;
        if !self.info.set_state_supported {
            return Err(EnvError::Unsupported {
                env: self.info.id.clone(),
                reason: self.info.set_state_note.clone(),
            });
        }
        if state.len() != names.len() {
            return Err(EnvError::StateDim {
                env: self.info.id.clone(),
                got: state.len(),
                expected: names.len(),
                names: names.join(", "),
            });
        }
        if let Some(&v) = state.iter().find(|v| !v.is_finite()) {
            return Err(EnvError::NotFinite { env: self.info.id.clone(), what: "state".into(), value: v });
        }
        Ok(())
    }

    /// Adds one env copy (reset without a seed) and returns its index.
    pub fn add_copy(&mut self) -> Result<u32, EnvError> {
        let mut body = vec![OP_ADD];
        put_u32(&mut body, 1);
        let reply = self.call("add", &body)?;
        let i = Rd { b: &reply, env: &self.info.id }.u32()?;
        self.copies.push(i);
        Ok(i)
    }

    /// Closes copy `index`.
    pub fn remove_copy(&mut self, index: u32) -> Result<(), EnvError> {
        self.copies.retain(|&i| i != index);
        let mut body = vec![OP_REMOVE];
        put_u32(&mut body, index);
        self.call("remove", &body).map(|_| ())
    }

    /// Test hooks: 0 makes the worker raise, 1 makes it hang, 2 makes it exit hard.
    #[doc(hidden)]
    pub fn debug(&mut self, kind: u8) -> Result<(), EnvError> {
        self.call("debug", &[OP_DEBUG, kind]).map(|_| ())
    }
}

fn finite(xs: Vec<f32>) -> Vec<f32> {
    xs.into_iter().map(|x| if x.is_nan() { 0.0 } else { x.clamp(f32::MIN, f32::MAX) }).collect()
}

fn worker_error(env: &str, kind: u8, text: String, what: &str) -> EnvError {
    match kind {
        ERR_UNKNOWN_ENV => EnvError::UnknownEnv(env.to_string()),
        ERR_UNSUPPORTED => EnvError::Unsupported { env: env.to_string(), reason: text },
        ERR_MISSING_PACKAGE => bridge_err(
            env,
            format!(
                "a Python package is missing in {venv}: {first}\nInstall it with `make setup`, or: \
                 {venv}/bin/pip install '{PIP_REQUIREMENT}'\n{text}",
                venv = venv_dir().display(),
                first = text.lines().next().unwrap_or(""),
            ),
        ),
        ERR_EXCEPTION => {
            bridge_err(env, format!("Python raised while answering `{what}`:\n{}", text.trim_end()))
        }
        _ => bridge_err(env, format!("worker rejected `{what}`: {text}")),
    }
}

/// A worker shared by the [`GymEnv`] handles of one env id in this process.
struct Shared {
    bridge: Mutex<GymBridge>,
}

fn pool() -> &'static Mutex<HashMap<String, Weak<Shared>>> {
    static POOL: OnceLock<Mutex<HashMap<String, Weak<Shared>>>> = OnceLock::new();
    POOL.get_or_init(Default::default)
}

fn lock(shared: &Shared) -> MutexGuard<'_, GymBridge> {
    shared.bridge.lock().unwrap_or_else(|p| p.into_inner())
}

/// One copy of a bridged env behind the [`Env`] trait. Gymnasium's own TimeLimit truncates.
pub struct GymEnv {
    shared: Arc<Shared>,
    index: u32,
    info: Arc<EnvInfo>,
    id: String,
}

impl GymEnv {
    /// A new copy of Gymnasium env `gym_id`, reported under `id` (`gym:Pendulum-v1` stays
    /// `gym:Pendulum-v1`, so checkpoints trained on it evaluate through the bridge again).
    /// Shares this process's worker for `gym_id` when one is running.
    pub fn make(gym_id: &str, id: &str) -> Result<Self, EnvError> {
        let mut pool = pool().lock().unwrap_or_else(|p| p.into_inner());
        if let Some(shared) = pool.get(gym_id).and_then(Weak::upgrade) {
            let added = lock(&shared).add_copy();
            if let Ok(index) = added {
                let info = lock(&shared).info.clone();
                return Ok(Self { shared, index, info, id: id.to_string() });
            }
        }
        let bridge = GymBridge::spawn(gym_id, 1)?;
        let info = bridge.info.clone();
        let shared = Arc::new(Shared { bridge: Mutex::new(bridge) });
        pool.retain(|_, w| w.strong_count() > 0);
        pool.insert(gym_id.to_string(), Arc::downgrade(&shared));
        Ok(Self { shared, index: 0, info, id: id.to_string() })
    }

    pub fn info(&self) -> &EnvInfo {
        &self.info
    }

    pub fn try_reset(&mut self, seed: Option<u64>) -> Result<Vec<f32>, EnvError> {
        let mut obs = lock(&self.shared).reset_indices(&[self.index], &[seed])?;
        Ok(obs.pop().unwrap_or_default())
    }

    pub fn try_step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        let mut steps = lock(&self.shared).step_indices(&[self.index], &[action.to_vec()])?;
        steps.pop().ok_or_else(|| bridge_err(&self.id, "empty step reply"))
    }

    /// The process id of the worker this copy runs in.
    pub fn worker_pid(&self) -> u32 {
        lock(&self.shared).worker_pid()
    }

    /// This copy's current frame.
    pub fn render(&self) -> Result<RgbImage, EnvError> {
        lock(&self.shared).render(self.index)
    }
}

fn mid_episode_failure(e: EnvError) -> ! {
    panic!("{e}\n(Env::reset/step have no error channel, so a failed Gymnasium worker panics; see docs/gym-bridge.md)")
}

impl Env for GymEnv {
    fn id(&self) -> &str {
        &self.id
    }
    fn observation_space(&self) -> &BoxSpace {
        &self.info.observation_space
    }
    fn observation_shape(&self) -> Vec<usize> {
        self.info.obs_shape.clone()
    }
    fn action_space(&self) -> &BoxSpace {
        &self.info.action_space
    }
    /// Panics (with the worker's traceback) when the worker has failed.
    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        let r = self.try_reset(seed);
        r.unwrap_or_else(|e| mid_episode_failure(e))
    }
    /// Panics (with the worker's traceback) when the worker has failed. A wrong-length action
    /// is padded with zeros / truncated, as the native envs tolerate it.
    fn step(&mut self, action: &[f32]) -> Step {
        let ad = self.info.action_space.dim();
        let mut a = action.to_vec();
        a.resize(ad, 0.0);
        let r = self.try_step(&a);
        r.unwrap_or_else(|e| mid_episode_failure(e))
    }
    fn state_names(&self) -> &'static [&'static str] {
        self.info.state_names
    }
    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        lock(&self.shared).set_state(self.index, state)
    }
    fn state_from_obs(&self, obs: &[f32]) -> Result<Vec<f64>, EnvError> {
        lock(&self.shared).state_from_obs(obs)
    }
    fn render_state(&self, state: &[f64]) -> Result<RgbImage, EnvError> {
        lock(&self.shared).render_state(state)
    }
    fn render_obs(&self, obs: &[f32]) -> Result<RgbImage, EnvError> {
        lock(&self.shared).render_obs(obs)
    }
    fn max_episode_steps(&self) -> usize {
        self.info.max_episode_steps.unwrap_or(usize::MAX)
    }
}

impl Drop for GymEnv {
    fn drop(&mut self) {
        let mut b = lock(&self.shared);
        if !b.is_dead() {
            let _ = b.remove_copy(self.index);
        }
    }
}
