//! The reload watcher against hostile files, on the real `protosac-serve` (issue 19, part 2): a
//! FIFO and a symlink to `/dev/zero` named `*.safetensors`, at startup and while serving, are
//! listed under `/readyz` failures and never read (the watcher keeps reloading, SIGTERM still
//! ends the server); a checkpoint over `--max-checkpoint-mib` is refused; a symlinked
//! checkpoint reloads when its target changes.

use crate::bad_checkpoints::{get_json, with_config};
use crate::common::{fixtures, heavy, Launch, Server};
use serde_json::Value;
use std::path::Path;
use std::time::{Duration, Instant};

const PROTO: &str = "pendulum-protosac-seed0";

fn mkfifo(path: &Path) {
    let ok = std::process::Command::new("mkfifo").arg(path).status().unwrap().success();
    assert!(ok, "mkfifo {}", path.display());
}

fn hostile_files(dir: &Path) {
    mkfifo(&dir.join("fifo.safetensors"));
    std::os::unix::fs::symlink("/dev/zero", dir.join("zero.safetensors")).unwrap();
}

/// Waits (generously) until `/readyz` satisfies `done`.
fn readyz_until(s: &Server, what: &str, done: impl Fn(&Value) -> bool) -> Value {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let (_, ready) = get_json(&format!("{}/readyz", s.url));
        if done(&ready) {
            return ready;
        }
        assert!(Instant::now() < deadline, "{what}: /readyz is {ready}\n{}", s.log());
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn failure<'a>(ready: &'a Value, id: &str) -> Option<&'a str> {
    ready["failures"].as_array()?.iter().find(|f| f["id"] == id)?["error"].as_str()
}

fn copy_proto(dir: &Path, name: &str) {
    std::fs::copy(fixtures().join(format!("{PROTO}.safetensors")), dir.join(name)).unwrap();
}

#[test]
fn a_fifo_and_a_dev_zero_symlink_at_startup_are_listed_and_never_read() {
    let _g = heavy();
    let models = tempfile::tempdir().unwrap();
    copy_proto(models.path(), "good.safetensors");
    hostile_files(models.path());
    let mut s = Server::launch(Launch { models, ..Default::default() });
    let ready = readyz_until(&s, "startup", |r| failure(r, "fifo").is_some() && failure(r, "zero").is_some());
    assert_eq!(ready["models"], 1, "{ready}");
    for id in ["fifo", "zero"] {
        assert!(failure(&ready, id).unwrap().contains("not a regular file"), "{ready}");
    }
    let pid = s.process().child.id().to_string();
    assert!(std::process::Command::new("kill").args(["-TERM", &pid]).status().unwrap().success());
    s.process().wait_exit("protosac-serve after SIGTERM beside a FIFO", Duration::from_secs(15));
}

#[test]
fn hostile_files_while_serving_do_not_freeze_reloads() {
    let _g = heavy();
    let models = tempfile::tempdir().unwrap();
    copy_proto(models.path(), "good.safetensors");
    let dir = models.path().to_path_buf();
    let mut s = Server::launch(Launch { models, ..Default::default() });
    hostile_files(&dir);
    readyz_until(&s, "the FIFO and /dev/zero listed", |r| {
        failure(r, "fifo").is_some() && failure(r, "zero").is_some()
    });
    // The watcher still loads what comes next.
    copy_proto(&dir, "later.safetensors");
    readyz_until(&s, "a checkpoint added after the FIFO", |r| r["models"] == 2);
    let pid = s.process().child.id().to_string();
    assert!(std::process::Command::new("kill").args(["-TERM", &pid]).status().unwrap().success());
    s.process().wait_exit("protosac-serve after SIGTERM beside a FIFO", Duration::from_secs(15));
}

#[test]
fn a_checkpoint_over_the_size_cap_is_refused() {
    let _g = heavy();
    let models = tempfile::tempdir().unwrap();
    copy_proto(models.path(), "good.safetensors"); // 1.3 MB
    std::fs::write(models.path().join("big.safetensors"), vec![0u8; 3 << 20]).unwrap();
    let s = Server::launch(Launch { models, args: &["--max-checkpoint-mib", "2"], ..Default::default() });
    let ready = readyz_until(&s, "big listed", |r| failure(r, "big").is_some());
    let err = failure(&ready, "big").unwrap();
    assert!(err.contains("3.0 MiB") && err.contains("--max-checkpoint-mib"), "{err}");
    assert_eq!(ready["models"], 1, "{ready}");
}

#[test]
fn a_symlinked_checkpoint_reloads_when_its_target_changes() {
    let _g = heavy();
    let models = tempfile::tempdir().unwrap();
    let targets = tempfile::tempdir().unwrap();
    let target = targets.path().join("agent.safetensors");
    copy_proto(targets.path(), "agent.safetensors");
    std::os::unix::fs::symlink(&target, models.path().join("linked.safetensors")).unwrap();
    let s = Server::launch(Launch { models, ..Default::default() });
    let (_, before) = get_json(&format!("{}/api/models/linked", s.url));
    assert_eq!(before["version"], 1, "{before}");
    // The target replaced atomically (as the trainer writes), with another step in its config.
    let tmp = targets.path().join(".agent.tmp");
    std::fs::write(&tmp, with_config(|c| c["step"] = 31_000.into())).unwrap();
    std::fs::rename(&tmp, &target).unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let (_, now) = get_json(&format!("{}/api/models/linked", s.url));
        if now["version"] == 2 {
            assert_eq!(now["step"], 31_000, "{now}");
            break;
        }
        assert!(Instant::now() < deadline, "the symlinked checkpoint never reloaded: {now}");
        std::thread::sleep(Duration::from_millis(100));
    }
}
