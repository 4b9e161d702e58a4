//! The dashboard in a real browser: starts the real `protosac-serve` binary on the two fixture
//! checkpoints (once without a token, once with `--token`), then runs
//! `node tests/browser/dashboard.mjs`, which drives Debian's chromium through playwright-core
//! (model picker → gallery → explorer → pruning → fidelity, and the token flow).
//!
//! Needs node, /usr/bin/chromium and tests/browser/node_modules/playwright-core, which
//! `make setup-test` (scripts/setup-browser.sh) installs; without them this test fails and says
//! so: it never skips.

use crate::common::{heavy, workspace, Server};
use std::io::Read;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const CHROMIUM: &str = "/usr/bin/chromium";
const TOKEN: &str = "dashboard-test-token";
/// The browser script stops itself after 120 s; this is the outer bound, so a hung browser
/// fails the test instead of hanging it.
const NODE_TIMEOUT: Duration = Duration::from_secs(150);

/// Fails (never skips) with the way to install what the browser test needs.
fn require_browser_tools(root: &Path) {
    const FIX: &str =
        "run `make setup-test` (scripts/setup-browser.sh installs chromium and playwright-core)";
    match Command::new("node").arg("--version").output() {
        Ok(o) if o.status.success() => {}
        Ok(o) => panic!("`node --version` failed ({}); the dashboard test needs Node.js: {FIX}", o.status),
        Err(e) => {
            panic!("node is not installed or not on PATH ({e}); the dashboard test needs Node.js: {FIX}")
        }
    }
    assert!(Path::new(CHROMIUM).exists(), "{CHROMIUM} is missing; the dashboard test needs it: {FIX}");
    assert!(
        root.join("tests/browser/node_modules/playwright-core/package.json").exists(),
        "tests/browser/node_modules/playwright-core is missing: {FIX}"
    );
}

/// Runs `node script args…` to completion (or kills it after `NODE_TIMEOUT`): (success,
/// stdout + stderr).
fn run_node(root: &Path, script: &str, args: &[&str]) -> (bool, String) {
    let mut child = Command::new("node")
        .arg(script)
        .args(args)
        .current_dir(root)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start node");
    let drain = |mut r: Box<dyn Read + Send>| {
        std::thread::spawn(move || {
            let mut s = String::new();
            let _ = r.read_to_string(&mut s);
            s
        })
    };
    let out = drain(Box::new(child.stdout.take().expect("stdout")));
    let err = drain(Box::new(child.stderr.take().expect("stderr")));
    let deadline = Instant::now() + NODE_TIMEOUT;
    let status = loop {
        if let Some(st) = child.try_wait().expect("wait for node") {
            break Some(st);
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let text = format!("{}{}", out.join().unwrap_or_default(), err.join().unwrap_or_default());
    match status {
        Some(st) => (st.success(), text),
        None => (false, format!("{text}\n(node was killed after {} s)", NODE_TIMEOUT.as_secs())),
    }
}

#[test]
fn dashboard_in_chromium() {
    let root = workspace();
    require_browser_tools(&root);
    let _one_at_a_time = heavy();
    let open = Server::start(None);
    let guarded = Server::start(Some(TOKEN));
    let out_dir = tempfile::Builder::new().prefix("protosac-dashboard-").tempdir().expect("tempdir").keep();
    let out_arg = out_dir.to_string_lossy().to_string();
    let (ok, output) = run_node(
        &root,
        "tests/browser/dashboard.mjs",
        &[open.url.as_str(), "--auth-url", guarded.url.as_str(), "--token", TOKEN, "--out", out_arg.as_str()],
    );
    println!("{output}");
    assert!(
        ok,
        "the browser test failed:\n{output}\n--- server (no token) stderr:\n{}\n--- server (--token) stderr:\n{}",
        open.log(),
        guarded.log()
    );
    assert!(output.contains("PASS: dashboard"), "node exited 0 without PASS:\n{output}");
}

/// The dashboard on a Shared-PW-Net (eq. 9) and a gSDE ProtoSAC. The fixtures were made with
/// `protosac distill --teacher tests/fixtures/models/pendulum-sac-seed0.safetensors --states 2000
/// --epochs 10 --prototypes 5 --hp head_epochs=5 --hp latent_dim=6` and `protosac train --env
/// MountainCarContinuous-v0 --algo protosac --steps 400 --hp batch_size=64 --hp
/// warmup_updates=50 --hp n_prototypes=6 --hp latent_dim=8 --hp encoder_arch=[32] --hp
/// "policy_kwargs=dict(net_arch=[32, 32])"`.
#[test]
fn shared_pw_net_and_gsde_models_in_chromium() {
    let root = workspace();
    require_browser_tools(&root);
    let _one_at_a_time = heavy();
    let heads = root.join("tests/fixtures/heads");
    let server = Server::serving(
        None,
        &[
            heads.join("pendulum-shared_pw_net.safetensors"),
            heads.join("mountaincar-protosac-gsde.safetensors"),
        ],
    );
    let (ok, output) = run_node(
        &root,
        "tests/browser/prototype_heads.mjs",
        &[server.url.as_str(), "pendulum-shared_pw_net", "mountaincar-protosac-gsde"],
    );
    println!("{output}");
    assert!(ok && output.contains("PASS: prototype heads"), "{output}\n--- server stderr:\n{}", server.log());
}

/// The dashboard on a sweep directory (`sweeps.rs` builds it from the fixture checkpoints):
/// the picker grouped by cell with status badges and latest evaluations, a cell's model button,
/// and the page following a new sweep.json, a new evaluation and a malformed sweep.json
/// without a reload (`tests/browser/sweep_picker.mjs`).
#[test]
fn sweep_picker_in_chromium() {
    use crate::sweeps::{initial_sweep, sweep_models_dir, SWEEP_SUBDIR};
    use inspector_explain::sweep::CellStatus;
    let root = workspace();
    require_browser_tools(&root);
    let _one_at_a_time = heavy();
    let dir = sweep_models_dir();
    let sweep_dir = dir.path().join(SWEEP_SUBDIR);
    // The next sweep.json, written through the schema's own writer beside the served one (the
    // browser script renames it into place, as the sweep process's atomic write does).
    let staging = tempfile::tempdir_in(dir.path().parent().expect("a parent")).expect("tempdir");
    let mut next = initial_sweep();
    let after = [CellStatus::Failed, CellStatus::Done, CellStatus::Running];
    for (cell, status) in next.cells.iter_mut().zip(after) {
        cell.status = status;
        cell.attempts += 1;
    }
    next.cells[0].exit_code = Some(1);
    next.write(staging.path()).expect("write the next sweep.json");
    // The row the fixture leaves half-written is finished, so the script's new row is a row.
    crate::sweeps::finish_the_row_being_written(&sweep_dir);
    let server = Server::on_dir(None, dir);
    let out_dir =
        tempfile::Builder::new().prefix("protosac-sweep-picker-").tempdir().expect("tempdir").keep();
    let (ok, output) = run_node(
        &root,
        "tests/browser/sweep_picker.mjs",
        &[
            server.url.as_str(),
            sweep_dir.to_str().expect("a UTF-8 path"),
            staging.path().join("sweep.json").to_str().expect("a UTF-8 path"),
            "--out",
            out_dir.to_str().expect("a UTF-8 path"),
        ],
    );
    println!("{output}");
    assert!(ok && output.contains("PASS: sweep picker"), "{output}\n--- server stderr:\n{}", server.log());
}

/// The episode player (`tests/browser/episode_player.mjs`, issue 20): a ProtoSAC episode
/// scrubbed step by step (the most active prototype and its source frame change with the
/// step), a raster click and "Load into explorer" put the step's state into the explorer, a
/// 999-step MountainCar episode (the gSDE fixture of `shared_pw_net_and_gsde_models_in_chromium`)
/// makes no more DOM nodes and fetches only the frames near the step shown, and a SAC episode
/// shows no prototype parts; every value is checked against the server's episode JSON. A
/// second server with `--token` serves the episode and its frames through the token.
#[test]
fn episode_player_in_chromium() {
    let root = workspace();
    require_browser_tools(&root);
    let _one_at_a_time = heavy();
    let fixtures = crate::common::fixtures();
    let files = [
        fixtures.join("pendulum-protosac-seed0.safetensors"),
        fixtures.join("pendulum-sac-seed0.safetensors"),
        root.join("tests/fixtures/heads/mountaincar-protosac-gsde.safetensors"),
    ];
    let server = Server::serving(None, &files);
    let guarded = Server::serving(Some(TOKEN), &files[..1]);
    let out_dir =
        tempfile::Builder::new().prefix("protosac-episode-player-").tempdir().expect("tempdir").keep();
    let (ok, output) = run_node(
        &root,
        "tests/browser/episode_player.mjs",
        &[
            server.url.as_str(),
            "pendulum-protosac-seed0",
            "pendulum-sac-seed0",
            "mountaincar-protosac-gsde",
            "--auth-url",
            guarded.url.as_str(),
            "--token",
            TOKEN,
            "--out",
            out_dir.to_str().expect("a UTF-8 path"),
        ],
    );
    println!("{output}");
    assert!(
        ok && output.contains("PASS: episode player"),
        "{output}\n--- server stderr:\n{}\n--- server (--token) stderr:\n{}",
        server.log(),
        guarded.log()
    );
}
