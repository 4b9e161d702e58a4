//! Helpers shared by the test modules: the Gymnasium reference fixture written by
//! `scripts/gym_parity_fixture.py`, the check that the managed venv can run the bridge,
//! observation comparison, and waiting on a process condition with a deadline.

use std::path::PathBuf;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use inspector_envs::bridge::{venv_dir, BridgeOptions};
use serde::Deserialize;

#[derive(Deserialize)]
pub struct Fixture {
    pub gymnasium_version: String,
    pub cases: Vec<Case>,
    pub renders: Vec<Render>,
}

/// One episode replayed from an explicit initial state.
#[derive(Deserialize)]
pub struct Case {
    pub env_id: String,
    pub name: String,
    pub initial_state: Vec<f64>,
    pub initial_obs: Vec<f32>,
    pub actions: Vec<Vec<f32>>,
    pub obs: Vec<Vec<f32>>,
    pub rewards: Vec<f64>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
}

/// One `rgb_array` frame saved as a PNG.
#[derive(Clone, Deserialize)]
pub struct Render {
    pub env_id: String,
    pub state: Vec<f64>,
    pub last_u: Option<f32>,
    pub file: String,
}

pub fn fixture_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

pub fn load() -> Fixture {
    let path = fixture_dir().join("gym_parity.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| {
        panic!("{}: {e} (regenerate with scripts/gym_parity_fixture.py)", path.display())
    });
    let fixture: Fixture = serde_json::from_str(&text).expect("malformed gym_parity.json");
    assert_eq!(fixture.gymnasium_version, "1.4.0");
    fixture
}

/// Fails (once, clearly) when the venv cannot run the bridge's envs: the bridge tests need the
/// managed venv with `gymnasium[mujoco,box2d]==1.4.0` and are never skipped without it.
pub fn require_bridge() {
    static CHECK: OnceLock<Result<(), String>> = OnceLock::new();
    let r = CHECK.get_or_init(|| {
        let py = BridgeOptions::default().python;
        let out = std::process::Command::new(&py)
            .args(["-c", "import gymnasium, mujoco, Box2D; assert gymnasium.__version__ == '1.4.0'"])
            .output();
        match out {
            Ok(o) if o.status.success() => Ok(()),
            Ok(o) => Err(String::from_utf8_lossy(&o.stderr).into_owned()),
            Err(e) => Err(format!("{}: {e}", py.display())),
        }
    });
    if let Err(e) = r {
        panic!(
            "the Gymnasium bridge needs gymnasium[mujoco,box2d]==1.4.0 in {}: run `make setup-test`\n{e}",
            venv_dir().display()
        );
    }
}

pub fn max_abs_diff(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len(), "observation lengths differ");
    a.iter().zip(b).map(|(&x, &y)| (x as f64 - y as f64).abs()).fold(0.0, f64::max)
}

/// True once process `pid` has ended: no such process, or a zombie nobody has reaped yet
/// (`kill -0` still succeeds on those, but they run nothing).
pub fn process_gone(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        // The state follows the parenthesised command name, which may itself hold spaces.
        Ok(stat) => stat.rsplit_once(')').is_some_and(|(_, rest)| rest.trim_start().starts_with(['Z', 'X'])),
        Err(_) => true,
    }
}

/// Polls `done` until it holds or `deadline` has passed; returns whether it held. Deadlines are
/// generous (the machine may be two shared cores): a pass is decided by the condition, the
/// deadline only stops a test that would otherwise wait forever.
pub fn wait_until(deadline: Duration, mut done: impl FnMut() -> bool) -> bool {
    let end = Instant::now() + deadline;
    loop {
        if done() {
            return true;
        }
        if Instant::now() >= end {
            return false;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}
