//! The Gymnasium bridge against the native ports and against failing workers. These need the
//! managed venv with `gymnasium[mujoco,box2d]==1.4.0`; without it they fail and say so (run
//! `make setup-test`), they are never skipped.

use std::time::{Duration, Instant};

use inspector_envs::bridge::{venv_dir, without_build_shim, BridgeOptions, GymBridge, GymEnv};
use inspector_envs::{make_env, Env, EnvError};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::common::{max_abs_diff, process_gone, require_bridge, wait_until};

const TOL: f64 = 1e-5;

#[test]
fn native_and_bridged_pendulum_agree() {
    require_bridge();
    let mut native = make_env("Pendulum-v1").unwrap();
    let mut bridged = make_env("gym:Pendulum-v1").unwrap();
    assert_eq!(bridged.id(), "gym:Pendulum-v1");
    assert_eq!(native.observation_space(), bridged.observation_space());
    assert_eq!(native.action_space(), bridged.action_space());
    assert_eq!(native.max_episode_steps(), bridged.max_episode_steps());
    assert_eq!(native.state_names(), bridged.state_names());
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (mut worst_obs, mut worst_reward, mut steps) = (0.0f64, 0.0f64, 0usize);
    for case in 0..4 {
        // Reset RNGs differ (numpy PCG64 vs ChaCha8), so both start from the same explicit state.
        native.reset(Some(case)).unwrap();
        bridged.reset(Some(case)).unwrap();
        let state = [rng.gen_range(-std::f64::consts::PI..std::f64::consts::PI), rng.gen_range(-1.0..1.0)];
        let (o0, o1) = (native.set_state(&state).unwrap(), bridged.set_state(&state).unwrap());
        assert!(max_abs_diff(&o0, &o1) <= TOL, "initial obs {o0:?} vs {o1:?}");
        for t in 0..200 {
            // Actions beyond the bounds exercise the clipping too.
            let a = [rng.gen_range(-2.5f32..2.5)];
            let (s0, s1) = (native.step(&a).unwrap(), bridged.step(&a).unwrap());
            let (eo, er) = (max_abs_diff(&s0.obs, &s1.obs), (s0.reward - s1.reward).abs());
            worst_obs = worst_obs.max(eo);
            worst_reward = worst_reward.max(er);
            steps += 1;
            assert!(eo <= TOL && er <= TOL, "case {case} step {t}: {s0:?} vs {s1:?}");
            assert_eq!((s0.terminated, s0.truncated), (s1.terminated, s1.truncated), "case {case} step {t}");
            if s0.truncated {
                assert_eq!(t, 199, "TimeLimit truncates at 200 steps");
            }
        }
    }
    println!("native vs bridged Pendulum-v1: {steps} steps, max |obs err| {worst_obs:.2e}, max |reward err| {worst_reward:.2e}");
}

#[test]
fn vectorised_reset_and_step() {
    require_bridge();
    let mut b = GymBridge::spawn("Pendulum-v1", 4).unwrap();
    assert_eq!(b.num_envs(), 4);
    let obs = b.reset(&[Some(1), Some(2), Some(1), None]).unwrap();
    assert_eq!(obs.len(), 4);
    assert_eq!(obs[0], obs[2], "same seed, same start");
    assert_ne!(obs[0], obs[1]);
    for t in 0..200 {
        let acts = vec![vec![0.5], vec![-1.0], vec![0.5], vec![2.0]];
        let steps = b.step(&acts).unwrap();
        assert_eq!(steps.len(), 4);
        assert_eq!(steps[0], steps[2], "step {t}: identical copies stay identical");
        assert_ne!(steps[0].obs, steps[1].obs);
        let want_trunc = t == 199;
        assert!(steps.iter().all(|s| s.truncated == want_trunc && !s.terminated), "step {t}");
    }
    // A subset of copies, and an action of the wrong length.
    let s = b.step_indices(&[3], &[vec![0.0]]).unwrap();
    assert_eq!(s.len(), 1);
    assert!(matches!(b.step(&vec![vec![0.0, 1.0]; 4]), Err(EnvError::ActionDim { .. })));
    let img = b.render(1).unwrap();
    assert_eq!((img.width, img.height), (500, 500));
}

#[test]
fn a_raising_worker_gives_its_traceback_and_stays_usable() {
    require_bridge();
    let mut b = GymBridge::spawn("Pendulum-v1", 1).unwrap();
    b.reset(&[Some(0)]).unwrap();
    let e = b.debug(0).unwrap_err().to_string();
    println!("raising worker: {e}");
    assert!(e.contains("Traceback (most recent call last)"), "{e}");
    assert!(e.contains("RuntimeError: debug: raised on request"), "{e}");
    // An exception inside Gymnasium itself (set_state on a copy that does not exist).
    let e = b.set_state(9, &[0.0, 0.0]).unwrap_err().to_string();
    assert!(e.contains("no env copy 9"), "{e}");
    assert_eq!(b.step(&[vec![0.0]]).unwrap().len(), 1);
}

#[test]
fn a_crashed_worker_gives_a_clear_error_never_a_hang() {
    require_bridge();
    // Killed from outside. The timeout is long, so an error that waited for it (a hang) reads
    // "did not answer" and fails here whatever the machine's speed.
    let opts = BridgeOptions { timeout: Duration::from_secs(600), ..BridgeOptions::default() };
    let mut b = GymBridge::spawn_with("Pendulum-v1", 1, &opts).unwrap();
    b.reset(&[Some(0)]).unwrap();
    let pid = b.worker_pid();
    assert!(std::process::Command::new("kill").args(["-9", &pid.to_string()]).status().unwrap().success());
    let e = b.step(&[vec![0.0]]).unwrap_err().to_string();
    assert!(!e.contains("did not answer"), "the death was seen only at the timeout: {e}");
    assert!(e.contains(&format!("pid {pid}")) && (e.contains("exited") || e.contains("signal")), "{e}");
    assert!(e.contains("Gymnasium bridge (Pendulum-v1)"), "{e}");
    println!("killed worker: {e}");
    let e2 = b.reset(&[None]).unwrap_err().to_string();
    assert!(e2.contains("worker is gone"), "{e2}");

    // Exits by itself, with something on stderr.
    let mut b = GymBridge::spawn("Pendulum-v1", 1).unwrap();
    let e = b.debug(2).unwrap_err().to_string();
    assert!(e.contains("exit status: 3") && e.contains("debug: exiting hard"), "{e}");
    println!("exiting worker: {e}");

    // Through the Env trait: the same error from step, never a panic, and every later call
    // fails too.
    let mut env = GymEnv::make("MountainCarContinuous-v0", "gym:MountainCarContinuous-v0").unwrap();
    env.reset(Some(0)).unwrap();
    let pid = env.worker_pid();
    std::process::Command::new("kill").args(["-9", &pid.to_string()]).status().unwrap();
    let e = env.step(&[0.0]).unwrap_err();
    assert!(matches!(e, EnvError::Bridge { .. }), "{e}");
    let msg = e.to_string();
    assert!(msg.contains("Gymnasium bridge") && msg.contains(&format!("pid {pid}")), "{msg}");
    let e = env.reset(None).unwrap_err().to_string();
    assert!(e.contains("worker is gone"), "{e}");
    // A later make_env for the same id starts a fresh worker.
    drop(env);
    let mut env = make_env("gym:MountainCarContinuous-v0").unwrap();
    env.reset(Some(0)).unwrap();
    env.step(&[0.5]).unwrap();
}

#[test]
fn a_hanging_worker_times_out_and_is_killed() {
    require_bridge();
    let opts = BridgeOptions { timeout: Duration::from_secs(2), ..BridgeOptions::default() };
    let mut b = GymBridge::spawn_with("Pendulum-v1", 1, &opts).unwrap();
    let pid = b.worker_pid();
    let t = Instant::now();
    let e = b.debug(1).unwrap_err().to_string();
    let waited = t.elapsed();
    println!("hung worker: {e} (after {waited:?})");
    // At least the timeout; the upper bound only says it did not hang on (the kill and the
    // reaping after it take well under a second on an idle machine).
    assert!(waited >= Duration::from_secs(2) && waited < Duration::from_secs(60), "{waited:?}");
    assert!(e.contains("did not answer `debug` within 2.0 s") && e.contains("killed"), "{e}");
    assert!(
        wait_until(Duration::from_secs(30), || process_gone(pid)),
        "the hung worker {pid} was not killed"
    );
}

#[test]
fn the_worker_exits_when_its_parent_lets_go() {
    require_bridge();
    let b = GymBridge::spawn("Pendulum-v1", 1).unwrap();
    let pid = b.worker_pid();
    drop(b);
    let gone = wait_until(Duration::from_secs(30), || process_gone(pid));
    assert!(gone, "worker {pid} still running 30 s after its bridge was dropped");
}

#[test]
fn unknown_and_unsupported_ids_and_missing_packages_are_clear() {
    require_bridge();
    let e = make_env("NoSuchEnv-v0").err().expect("unknown id");
    assert!(matches!(e, EnvError::UnknownEnv(_)), "{e}");
    assert!(e.to_string().contains("unknown environment id `NoSuchEnv-v0`"), "{e}");
    let e = make_env("CartPole-v1").err().expect("discrete actions");
    assert!(matches!(e, EnvError::Unsupported { .. }) && e.to_string().contains("Discrete"), "{e}");

    // A Python without the packages: the system python3 with -E, so the PYTHONPATH shim that
    // .cargo/config.toml sets (which makes the venv importable) does not apply.
    let wrapper = std::env::temp_dir().join(format!("protosac-bare-python-{}", std::process::id()));
    std::fs::write(&wrapper, "#!/bin/sh\nexec /usr/bin/python3 -E -s \"$@\"\n").unwrap();
    std::fs::set_permissions(&wrapper, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    let bare = std::process::Command::new(&wrapper)
        .args(["-c", "import numpy, gymnasium"])
        .stderr(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(!bare.success(), "the system python3 has numpy and gymnasium: this check needs one without");
    let opts = BridgeOptions { python: wrapper.clone(), ..BridgeOptions::default() };
    let e = GymBridge::spawn_with("Pendulum-v1", 1, &opts).err().expect("missing packages").to_string();
    let _ = std::fs::remove_file(&wrapper);
    println!("missing package: {e}");
    assert!(e.contains("a Python package is missing") && e.contains("No module named"), "{e}");
    assert!(e.contains("pip install 'gymnasium[mujoco,box2d]==1.4.0'") && e.contains("make setup"), "{e}");
    let opts = BridgeOptions { python: "/nonexistent/bin/python".into(), ..BridgeOptions::default() };
    let e = GymBridge::spawn_with("Pendulum-v1", 1, &opts).err().expect("no python").to_string();
    assert!(e.contains("/nonexistent/bin/python") && e.contains("make setup"), "{e}");
}

#[test]
fn inverted_pendulum_steps_renders_and_restores() {
    require_bridge();
    let mut env = make_env("InvertedPendulum-v5").unwrap();
    assert_eq!(env.observation_space().dim(), 4);
    assert_eq!(env.action_space().dim(), 1);
    assert_eq!(env.max_episode_steps(), 1000);
    assert_eq!(env.state_names(), &["qpos[0]", "qpos[1]", "qvel[0]", "qvel[1]"]);
    let obs = env.reset(Some(0)).unwrap();
    let mut total = 0.0;
    let mut last = obs.clone();
    for _ in 0..20 {
        let s = env.step(&[0.0]).unwrap();
        total += s.reward;
        last = s.obs;
        if s.terminated {
            break;
        }
    }
    assert!(total >= 1.0);
    // Observation = qpos ++ qvel, so restoring it is exact.
    let state = env.state_from_obs(&last).unwrap();
    let back = env.set_state(&state).unwrap();
    assert!(max_abs_diff(&back, &last) < 1e-6, "{back:?} vs {last:?}");
    // The gallery's path: render_obs = state_from_obs + set_state in a scratch copy + render.
    let img = env.render_obs(&last).unwrap();
    assert_eq!((img.width, img.height), (480, 480));
    let first = &img.data[..3];
    assert!(img.data.chunks(3).any(|p| p != first), "a frame, not a blank image");
    let tilted = env.render_obs(&[0.0, 0.15, 0.0, 0.0]).unwrap();
    assert_ne!(tilted.data, img.data);
    assert!(matches!(env.render_obs(&[0.0; 3]), Err(EnvError::ObsDim { .. })));
}

#[test]
fn mujoco_and_box2d_state_restoration() {
    require_bridge();
    for id in ["Hopper-v5", "LunarLanderContinuous-v3"] {
        let mut env = make_env(id).unwrap();
        let mut obs = env.reset(Some(1)).unwrap();
        for _ in 0..5 {
            obs = env.step(&vec![0.1; env.action_space().dim()]).unwrap().obs;
        }
        let state = env.state_from_obs(&obs).unwrap();
        let back = env.set_state(&state).unwrap();
        let n = if id.starts_with("Lunar") { 6 } else { obs.len() };
        assert!(max_abs_diff(&back[..n], &obs[..n]) < 1e-4, "{id}: {back:?} vs {obs:?}");
        let img = env.render_obs(&obs).unwrap();
        assert!(img.width > 0 && img.data.len() == (img.width * img.height * 3) as usize, "{id}");
    }
}

#[test]
fn the_worker_exits_when_its_parent_process_dies() {
    require_bridge();
    // The worker's parent is a shell that exits once the test creates `go`, while the worker's
    // stdin (this test's pipe) stays open: only the worker's parent watch can end it. `go`
    // comes after the worker has answered a request, so its watch is running by then (a shell
    // that died earlier would leave the worker nothing to notice).
    let opts = BridgeOptions::default();
    let dir = tempfile::tempdir().unwrap();
    let go = dir.path().join("go");
    let mut sh = std::process::Command::new("sh")
        .arg("-c")
        .arg(format!(
            // Non-interactive sh gives a background job /dev/null as stdin unless told.
            "exec 3<&0; \"{}\" -u \"{}\" <&3 3<&- & echo $!; i=0; while [ ! -e \"{}\" ] && [ $i -lt 3000 ]; do sleep 0.02; i=$((i+1)); done",
            opts.python.display(),
            opts.script.display(),
            go.display()
        ))
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = std::io::BufReader::new(sh.stdout.take().unwrap());
    let mut line = String::new();
    std::io::BufRead::read_line(&mut out, &mut line).unwrap();
    let pid: u32 = line.trim().parse().unwrap_or_else(|_| panic!("not a pid: {line:?}"));
    // Any one-byte request gets an answer ("hello must come first") from the request loop.
    let mut stdin = sh.stdin.take().unwrap();
    std::io::Write::write_all(&mut stdin, &[1, 0, 0, 0, 0]).unwrap();
    let mut head = [0u8; 4];
    std::io::Read::read_exact(&mut out, &mut head).unwrap();
    let mut reply = vec![0u8; u32::from_le_bytes(head) as usize];
    std::io::Read::read_exact(&mut out, &mut reply).unwrap();
    assert_eq!(reply.first(), Some(&1), "an error reply to an empty request");
    std::fs::write(&go, b"").unwrap();
    sh.wait().unwrap();
    // The watch looks once a second.
    let gone = wait_until(Duration::from_secs(30), || process_gone(pid));
    assert!(gone, "worker {pid} outlived its parent by 30 s");
    drop(stdin);
}

/// The README's setup installs the bridge from scripts/requirements (Gymnasium's declared
/// extras, pinned by the constraints) and keeps those wheels. A fresh venv built from exactly
/// that spec and those wheels, with nothing else in it (no torch, no test tools), must start,
/// step and render every paper environment through the worker. A requirement the spec fails
/// to bring in (`packaging` once was) fails here even when the developer's own venv has it.
#[test]
fn a_venv_with_only_the_bridge_spec_runs_every_paper_env() {
    let req = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../scripts/requirements"));
    let wheels = venv_dir().join("bridge-wheels");
    assert!(wheels.is_dir(), "{} is missing: run `make setup`", wheels.display());
    let dir = tempfile::tempdir().unwrap();
    let venv = dir.path().join("venv");
    let run = |cmd: &mut std::process::Command| {
        // Cargo puts the build shim on PYTHONPATH; the fresh venv must see only its own packages.
        without_build_shim(cmd);
        let out = cmd.output().unwrap_or_else(|e| panic!("{cmd:?}: {e}"));
        assert!(out.status.success(), "{cmd:?}: {}", String::from_utf8_lossy(&out.stderr));
    };
    run(std::process::Command::new("python3").args(["-m", "venv"]).arg(&venv));
    let pip = venv.join("bin/pip");
    run(std::process::Command::new(&pip)
        .args(["install", "--quiet", "--no-index", "--find-links"])
        .arg(&wheels)
        .arg("-r")
        .arg(req.join("bridge.txt"))
        .arg("-c")
        .arg(req.join("constraints.txt")));
    let python = venv.join("bin/python");
    let mut import_torch = std::process::Command::new(&python);
    without_build_shim(import_torch.args(["-c", "import torch"]));
    let torch = import_torch.output().unwrap();
    assert!(!torch.status.success(), "the bridge-only venv must not have torch");
    let opts = BridgeOptions { python, ..BridgeOptions::default() };
    let paper = [
        "Pendulum-v1",
        "MountainCarContinuous-v0",
        "InvertedPendulum-v5",
        "LunarLanderContinuous-v3",
        "HalfCheetah-v5",
        "Hopper-v5",
        "Humanoid-v5",
        "CarRacing-v3",
    ];
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for id in paper {
        let mut b = GymBridge::spawn_with(id, 1, &opts).unwrap_or_else(|e| panic!("{id}: {e}"));
        let obs = b.reset(&[Some(0)]).unwrap_or_else(|e| panic!("{id}: {e}"));
        assert_eq!(obs[0].len(), b.info().observation_space.dim(), "{id}");
        let space = b.info().action_space.clone();
        for _ in 0..5 {
            let a: Vec<f32> =
                space.low.iter().zip(&space.high).map(|(&l, &h)| rng.gen_range(l..=h)).collect();
            let s = b.step(&[a]).unwrap_or_else(|e| panic!("{id}: {e}"));
            assert!(s[0].reward.is_finite(), "{id}");
        }
        let img = b.render(0).unwrap_or_else(|e| panic!("{id} render: {e}"));
        let first = &img.data[..3];
        assert!(img.data.chunks(3).any(|p| p != first), "{id}: a frame, not a blank image");
    }
}
