//! Preemption-safe runs through the real binary: `protosac train --resume auto
//! --save-replay-buffer`, sent SIGTERM mid-run, exits 75 with a checkpoint and its sidecar;
//! the same command again finishes, and its `agent.safetensors` equals an uninterrupted run's
//! (tensors bit for bit, config but the times); a third time it says the run is finished and
//! exits 0. A replay buffer too large to save is refused at start.

use crate::common::{fails, ok, protosac_command, read_json};
use inspector_core::checkpoint::{self, CheckpointConfig};
use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

/// The sweep cell's command shape on a tiny SAC run of `env` (1500 steps, a checkpoint every
/// 100).
fn args_on(env: &str, out: &Path) -> Vec<String> {
    #[rustfmt::skip]
    let a = [
        "train", "--env", env, "--algo", "sac", "--steps", "1500", "--seed", "4",
        "--out", out.to_str().unwrap(), "--resume", "auto", "--save-replay-buffer",
        "--checkpoint-every", "100", "--eval-freq", "500", "--eval-episodes", "1", "--record", "none",
        "--hp", "policy_kwargs=dict(net_arch=[32, 32])", "--hp", "batch_size=32",
    ];
    a.iter().map(|s| s.to_string()).collect()
}

fn untimed(c: CheckpointConfig) -> CheckpointConfig {
    CheckpointConfig { train_seconds: None, train_cpu: None, ..c }
}

#[test]
fn sigterm_exits_75_and_the_same_command_finishes_the_run_exactly() {
    interrupted_and_continued("Pendulum-v1", false);
}

/// Slurm (`scancel`, `scontrol requeue`, preemption) and Ray (`ray job stop`) signal every
/// process of the job, so the Gymnasium bridge's worker gets the SIGTERM too: it must outlive
/// it, so that the step in progress completes and the sidecar holds the env's snapshot.
#[test]
fn sigterm_to_the_whole_process_group_of_a_bridged_env_resumes_exactly() {
    interrupted_and_continued("gym:Pendulum-v1", true);
}

/// Trains `env` whole, and again interrupted by SIGTERM (to the run's process group when
/// `group`, else to its pid) and continued by the same command: the two end equal.
fn interrupted_and_continued(env: &str, group: bool) {
    use std::os::unix::process::CommandExt;
    let dir = tempfile::tempdir().unwrap();
    let (whole, cut) = (dir.path().join("whole"), dir.path().join("cut"));
    let args = |out: &Path| args_on(env, out);
    let a = args(&whole);
    let stdout = ok(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(stdout.contains("trained 1500 steps"), "{stdout}");

    // Started, then SIGTERM once its first checkpoint is on disk (mid-run, mid-episode or not).
    let b = args(&cut);
    let mut command = protosac_command();
    command.args(&b).stdout(Stdio::piped()).stderr(Stdio::piped()).process_group(0);
    let child = command.spawn().unwrap();
    let first = cut.join("checkpoints/step_100.safetensors");
    let t = Instant::now();
    while !first.exists() {
        assert!(t.elapsed() < Duration::from_secs(120), "no first checkpoint");
        std::thread::sleep(Duration::from_millis(5));
    }
    // `kill -TERM -PGID`: the run and every process it started.
    let pid = if group { format!("-{}", child.id()) } else { child.id().to_string() };
    assert!(std::process::Command::new("kill").args(["-TERM", "--", &pid]).status().unwrap().success());
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(75), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("interrupted at step"), "{stdout}");
    assert!(!cut.join("finished.json").exists());
    let stopped = checkpoint::read_config(&cut.join("agent.safetensors")).unwrap().step;
    assert!(stopped < 1500, "the signal came after the run ended (step {stopped})");
    let sidecar = cut.join(format!("checkpoints/step_{stopped}.state.safetensors"));
    assert!(sidecar.exists(), "{} missing", sidecar.display());

    // The same command continues it to 1500 steps.
    let stdout = ok(&b.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(stdout.contains("trained 1500 steps"), "{stdout}");
    let (ca, ta) = checkpoint::load(&whole.join("agent.safetensors")).unwrap();
    let (cb, tb) = checkpoint::load(&cut.join("agent.safetensors")).unwrap();
    assert_eq!(untimed(ca), untimed(cb));
    assert_eq!(ta.tensors.len(), tb.tensors.len());
    for (name, x) in &ta.tensors {
        assert!(x.equal(tb.get(name).unwrap()), "`{name}` differs from the uninterrupted run's");
    }
    // The directory reads as one run: as many episodes and evaluation rows as the whole run's.
    for log in ["monitor.csv", "evaluations.csv"] {
        let lines = |d: &Path| std::fs::read_to_string(d.join(log)).unwrap().lines().count();
        assert_eq!(lines(&whole), lines(&cut), "{log}");
    }
    let finished = read_json(&cut.join("finished.json"));
    assert_eq!((finished["step"].as_u64(), finished["target_steps"].as_u64()), (Some(1500), Some(1500)));
    assert_eq!(finished["checkpoint"], "agent.safetensors");
    assert!(finished["eval"]["mean"].is_number() && finished["wall_seconds"].is_number());

    // A third time: finished, nothing trained.
    let stdout = ok(&b.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(stdout.contains("already finished at step 1500"), "{stdout}");
}

#[test]
fn a_replay_buffer_too_large_to_save_is_refused_at_start() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    #[rustfmt::skip]
    let err = fails(&[
        "train", "--env", "Pendulum-v1", "--steps", "10", "--out", out.to_str().unwrap(),
        "--save-replay-buffer", "--replay-save-limit-gib", "0.01", "--record", "none",
    ]);
    // 1M rows of 44 bytes: its size, the limit and what to change are named.
    for part in [
        "42.0 MiB",
        "1000000 transitions of 44 bytes",
        "10.2 MiB limit",
        "--replay-save-limit-gib",
        "buffer_size",
    ] {
        assert!(err.contains(part), "{part}: {err}");
    }
    assert!(!out.join("agent.safetensors").exists(), "refused before training");
    // CarRacing's frames at a million rows (through the Gymnasium bridge).
    #[rustfmt::skip]
    let err = fails(&[
        "train", "--env", "CarRacing-v3", "--steps", "10", "--out", out.to_str().unwrap(),
        "--save-replay-buffer", "--hp", "buffer_size=1000000", "--record", "none",
    ]);
    assert!(err.contains("51.5 GiB") && err.contains("4.0 GiB limit"), "{err}");
}
