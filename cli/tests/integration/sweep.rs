//! `protosac sweep` end to end on real engines: the local backend (and its idempotence), a
//! single-node Slurm started by the test binary (job arrays without accounting, a requeued
//! task that resumes from its checkpoint, Shared-PW-Net behind `aftercorr`) and a Ray head
//! (the Jobs REST API). Tiny grids: Pendulum-v1, a few hundred steps per cell.

use super::clusters;
use super::common::{protosac_command, read_json, wait_until};
use std::path::Path;
use std::process::{Command, Output};
use std::time::Duration;

/// Long enough for a tiny sweep on 2 shared cores; never a timed assertion on speed.
const SWEEP_DEADLINE: Duration = Duration::from_secs(600);

/// The tiny grid every backend runs, with `steps` per training cell.
fn grid(out: &Path, steps: u32) -> Vec<String> {
    let mut v: Vec<String> = ["sweep", "--env", "Pendulum-v1", "--algos", "protosac,sac", "--seeds", "0,1"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    v.extend(["--steps".into(), steps.to_string(), "--out".into(), out.display().to_string()]);
    v.extend(["--record", "none", "--eval-episodes", "2"].map(String::from));
    v
}

fn run(args: &[String], env: &[(&str, &Path)]) -> Output {
    let mut c = protosac_command();
    c.args(args);
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().expect("run protosac sweep")
}

fn must_succeed(out: Output, what: &str) -> String {
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{what} failed:\n{text}");
    text
}

/// sweep.json's cells, every one done, each run finished at its target step.
fn assert_all_done(dir: &Path, cells: usize) -> serde_json::Value {
    let sweep = read_json(&dir.join("sweep.json"));
    let list = sweep["cells"].as_array().unwrap();
    assert_eq!(list.len(), cells, "{sweep:#}");
    for c in list {
        assert_eq!(c["status"], "done", "{c:#}");
        let run = dir.join(c["dir"].as_str().unwrap());
        let finished = read_json(&run.join("finished.json"));
        if let Some(steps) = c["steps"].as_u64() {
            assert_eq!(finished["step"].as_u64(), Some(steps), "{finished:#}");
            assert_eq!(finished["target_steps"].as_u64(), Some(steps), "{finished:#}");
            assert_eq!(c["latest_eval"]["step"].as_u64(), Some(steps), "{c:#}");
        }
        assert!(run.join("agent.safetensors").is_file());
    }
    sweep
}

#[test]
fn local_sweep_runs_the_grid_and_again_does_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("sweep");
    let mut args = grid(&dir, 300);
    args.extend(["--jobs", "2"].map(String::from));
    let text = must_succeed(run(&args, &[]), "the local sweep");
    assert!(text.contains("all 4 cells done"), "{text}");
    let first = assert_all_done(&dir, 4);
    let cell = &first["cells"][0];
    assert_eq!(cell["name"], "Pendulum-v1-protosac-default-seed0");
    assert_eq!(cell["attempts"], 1);
    let command: Vec<&str> =
        cell["command"].as_array().unwrap().iter().map(|a| a.as_str().unwrap()).collect();
    // Each of the 2 jobs gets its share of the cores, and every command resumes its own run.
    let cores = std::thread::available_parallelism().unwrap().get();
    assert_eq!(command[1..3], ["--threads", &(cores / 2).max(1).to_string()]);
    assert!(command.windows(2).any(|w| w == ["--resume", "auto"]), "{command:?}");
    let run_dir = dir.join("runs/Pendulum-v1-protosac-default-seed0");
    assert!(std::fs::metadata(run_dir.join("stdout.log")).unwrap().len() > 0);
    let model_time = std::fs::metadata(run_dir.join("agent.safetensors")).unwrap().modified().unwrap();

    // The same sweep again: every cell is done, nothing runs, nothing is rewritten.
    let text = must_succeed(run(&args, &[]), "the second local sweep");
    assert!(text.contains("all 4 cells done"), "{text}");
    let second = read_json(&dir.join("sweep.json"));
    assert_eq!(second["cells"], first["cells"]);
    assert_eq!(std::fs::metadata(run_dir.join("agent.safetensors")).unwrap().modified().unwrap(), model_time);

    // Other steps for the same cells would overwrite finished runs: refused, nothing touched.
    let other = grid(&dir, 400);
    let out = run(&other, &[]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--steps 400 (the sweep has 300)"), "{err}");
    assert_eq!(read_json(&dir.join("sweep.json")), second);
}

#[test]
fn slurm_sweep_runs_job_arrays_and_requeued_tasks_resume() {
    let slurm = clusters::slurm();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("sweep");
    let mut args = grid(&dir, 1500);
    args[4] = "protosac,sac,shared_pw_net".into();
    args.extend(["--backend", "slurm", "--checkpoint-every", "500"].map(String::from));
    args.extend(["--distill-hp", "states=500", "--distill-hp", "epochs=2"].map(String::from));
    let env = [("SLURM_CONF", slurm.conf.as_path())];
    let mut submit = args.clone();
    submit.push("--no-wait".into());
    must_succeed(run(&submit, &env), "submitting the Slurm sweep");
    let sweep = read_json(&dir.join("sweep.json"));
    let cells = sweep["cells"].as_array().unwrap();
    assert_eq!(cells.len(), 6, "{sweep:#}");
    for c in cells {
        assert!(matches!(c["status"].as_str(), Some("queued" | "running")), "{c:#}");
        assert!(c["job_id"].as_str().unwrap().contains('_'), "an array task id: {c:#}");
    }
    // The cell the time-limit signal goes to below is held back until then, so that it is
    // still training when the signal comes (2 CPUs: two cells run at a time).
    let usr1_name = "Pendulum-v1-sac-default-seed1";
    let usr1_job =
        cells.iter().find(|c| c["name"] == usr1_name).unwrap()["job_id"].as_str().unwrap().to_string();
    let hold = slurm.command("scontrol").args(["hold", &usr1_job]).output().unwrap();
    assert!(hold.status.success(), "{}", String::from_utf8_lossy(&hold.stderr));
    // This cluster keeps no accounting: the backend must not need sacct.
    let sacct = slurm.command("sacct").output().unwrap();
    assert!(!sacct.status.success(), "the test cluster was meant to run without accounting");

    // Preemption: requeue a running task once it has trained a few episodes.
    let name = "Pendulum-v1-sac-default-seed0";
    let job = cells.iter().find(|c| c["name"] == name).unwrap()["job_id"].as_str().unwrap().to_string();
    let run_dir = dir.join("runs").join(name);
    let episodes =
        || std::fs::read_to_string(run_dir.join("monitor.csv")).map(|t| t.lines().count() - 1).unwrap_or(0);
    wait_until("two episodes of the cell", SWEEP_DEADLINE, || episodes() >= 2);
    assert!(!run_dir.join("finished.json").exists(), "the cell finished before it could be requeued");
    let requeue = slurm.command("scontrol").args(["requeue", &job]).output().unwrap();
    assert!(requeue.status.success(), "{}", String::from_utf8_lossy(&requeue.stderr));
    // Slurm holds a requeued job back for a while (BeginTime); release it once the interrupted
    // instance is gone (its script wrote train's exit status, 75), as a job started while the
    // old one still completes is killed ("Job credential revoked").
    wait_until("the interrupted task checkpointed and back in the queue", SWEEP_DEADLINE, || {
        let exited = std::fs::read_to_string(run_dir.join("exit_code")).is_ok_and(|c| c.trim() == "75");
        let out = slurm.command("squeue").args(["-h", "-r", "-o", "%T|%r", "-j", &job]).output().unwrap();
        exited && String::from_utf8_lossy(&out.stdout).trim() == "PENDING|BeginTime"
    });
    let release =
        slurm.command("scontrol").args(["update", &format!("JobId={job}"), "StartTime=now"]).output();
    assert!(release.unwrap().status.success());

    // The time limit near: `--signal=B:USR1@LEAD` signals the batch shell alone, which is what
    // `scancel --batch --signal=USR1` does. The script passes it to train, which checkpoints
    // and exits 75, and the task requeues itself.
    let unhold = slurm.command("scontrol").args(["release", &usr1_job]).output().unwrap();
    assert!(unhold.status.success(), "{}", String::from_utf8_lossy(&unhold.stderr));
    let usr1_dir = dir.join("runs").join(usr1_name);
    let usr1_episodes =
        || std::fs::read_to_string(usr1_dir.join("monitor.csv")).map(|t| t.lines().count() - 1).unwrap_or(0);
    wait_until("two episodes of the held cell", SWEEP_DEADLINE, || usr1_episodes() >= 2);
    assert!(!usr1_dir.join("finished.json").exists(), "the held cell finished before the signal");
    // slurmctld may answer "Job can not be altered now, try again later" for a while.
    let mut signalled = String::new();
    wait_until("slurmctld taking the USR1", SWEEP_DEADLINE, || {
        let out = slurm.command("scancel").args(["--batch", "--signal=USR1", &usr1_job]).output().unwrap();
        signalled = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(out.status.success() || signalled.contains("try again later"), "{signalled}");
        out.status.success()
    });
    wait_until("the signalled task checkpointed and requeued itself", SWEEP_DEADLINE, || {
        let log = std::fs::read_to_string(usr1_dir.join("stderr.log")).unwrap_or_default();
        let out =
            slurm.command("squeue").args(["-h", "-r", "-o", "%T|%r", "-j", &usr1_job]).output().unwrap();
        log.contains("checkpointed before the time limit: requeueing")
            && String::from_utf8_lossy(&out.stdout).trim() == "PENDING|BeginTime"
    });
    let release_usr1 =
        slurm.command("scontrol").args(["update", &format!("JobId={usr1_job}"), "StartTime=now"]).output();
    assert!(release_usr1.unwrap().status.success());

    // The same command waits for everything.
    let text = must_succeed(run(&args, &env), "waiting for the Slurm sweep");
    assert!(text.contains("all 6 cells done"), "{text}");
    let sweep = assert_all_done(&dir, 6);
    let spw = sweep["cells"].as_array().unwrap().iter().find(|c| c["algo"] == "shared_pw_net").unwrap();
    assert_eq!(spw["depends_on"], "Pendulum-v1-sac-default-seed0");
    let stdout = std::fs::read_to_string(run_dir.join("stdout.log")).unwrap();
    let stderr = std::fs::read_to_string(run_dir.join("stderr.log")).unwrap();
    assert!(stdout.contains("interrupted at step") && stdout.contains("(exit 75)"), "{stdout}");
    assert!(stderr.contains("restart 1") && stderr.contains("== resuming from"), "{stderr}");
    // One run, continued: monitor.csv has one header and the episodes of 1500 steps.
    let monitor = std::fs::read_to_string(run_dir.join("monitor.csv")).unwrap();
    assert_eq!(monitor.lines().filter(|l| l.starts_with("r,")).count(), 1, "{monitor}");
    assert_eq!(monitor.lines().count() - 1, 1500 / 200, "{monitor}");
    // The USR1 cell: interrupted once by its own script, resumed, one run of 1500 steps.
    let usr1_stdout = std::fs::read_to_string(usr1_dir.join("stdout.log")).unwrap();
    let usr1_stderr = std::fs::read_to_string(usr1_dir.join("stderr.log")).unwrap();
    assert!(
        usr1_stdout.contains("interrupted at step") && usr1_stdout.contains("(exit 75)"),
        "{usr1_stdout}"
    );
    assert!(usr1_stderr.contains("== resuming from"), "{usr1_stderr}");
    let monitor = std::fs::read_to_string(usr1_dir.join("monitor.csv")).unwrap();
    assert_eq!(monitor.lines().filter(|l| l.starts_with("r,")).count(), 1, "{monitor}");
    assert_eq!(monitor.lines().count() - 1, 1500 / 200, "{monitor}");
    let status = Command::new(env!("CARGO_BIN_EXE_protosac"))
        .args(["sweep", "status"])
        .arg(&dir)
        .env("SLURM_CONF", &slurm.conf)
        .output()
        .unwrap();
    let table = must_succeed(status, "sweep status");
    assert!(table.contains("6 done, 0 failed"), "{table}");
}

#[test]
fn slurm_task_cancelled_in_the_queue_has_no_exit_status_of_an_earlier_attempt() {
    let slurm = clusters::slurm();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("sweep");
    let mut args = grid(&dir, 300);
    (args[4], args[6]) = ("sac".into(), "0".into());
    // Held in the queue, so that it is cancelled before its script runs.
    args.extend(
        ["--backend", "slurm", "--slurm-extra", "#SBATCH --begin=now+1hour", "--no-wait"].map(String::from),
    );
    // What an earlier attempt's script left in the run directory.
    let run_dir = dir.join("runs/Pendulum-v1-sac-default-seed0");
    std::fs::create_dir_all(&run_dir).unwrap();
    std::fs::write(run_dir.join("exit_code"), "75\n").unwrap();
    let env = [("SLURM_CONF", slurm.conf.as_path())];
    must_succeed(run(&args, &env), "submitting the held Slurm sweep");
    let sweep = read_json(&dir.join("sweep.json"));
    let job = sweep["cells"][0]["job_id"].as_str().unwrap().to_string();
    assert_eq!(sweep["cells"][0]["status"], "queued", "{sweep:#}");
    let cancel = slurm.command("scancel").arg(&job).output().unwrap();
    assert!(cancel.status.success(), "{}", String::from_utf8_lossy(&cancel.stderr));
    wait_until("the cancelled task gone from the queue", SWEEP_DEADLINE, || {
        let out = slurm.command("squeue").args(["-h", "-r", "-j", &job]).output().unwrap();
        String::from_utf8_lossy(&out.stdout).trim().is_empty()
    });
    let status =
        Command::new(env!("CARGO_BIN_EXE_protosac")).args(["sweep", "status"]).arg(&dir).envs(env).output();
    must_succeed(status.unwrap(), "sweep status");
    let cell = &read_json(&dir.join("sweep.json"))["cells"][0];
    assert_eq!(cell["status"], "failed", "{cell:#}");
    assert_eq!(cell["exit_code"], serde_json::Value::Null, "an earlier attempt's exit status: {cell:#}");
}

#[test]
fn ray_sweep_runs_the_grid_through_the_jobs_api() {
    let head = clusters::ray();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("sweep");
    let mut args = grid(&dir, 300);
    args.extend(["--backend", "ray", "--ray-address", &head.address].map(String::from));
    let text = must_succeed(run(&args, &[]), "the Ray sweep");
    assert!(text.contains("all 4 cells done"), "{text}");
    let sweep = assert_all_done(&dir, 4);
    for c in sweep["cells"].as_array().unwrap() {
        let id = c["job_id"].as_str().unwrap();
        let job = super::common::get_json(&format!("{}/api/jobs/{id}", head.address));
        assert_eq!(job["status"], "SUCCEEDED", "{job:#}");
        let log = dir.join(c["dir"].as_str().unwrap()).join("ray.log");
        assert!(std::fs::read_to_string(&log).unwrap().contains("trained 300 steps"), "{}", log.display());
    }
    assert_eq!(sweep["backend"]["kind"], "ray");
}

#[test]
fn a_ray_dashboard_that_does_not_answer_leaves_the_cells_as_they_were() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("sweep");
    // A port nothing listens on.
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let address = format!("http://127.0.0.1:{port}");
    let mut args = grid(&dir, 300);
    (args[4], args[6]) = ("sac".into(), "0".into());
    args.extend(["--backend", "ray", "--ray-address", &address, "--no-wait"].map(String::from));
    // Submitting needs the dashboard: refused, with the cell written down as pending.
    let out = run(&args, &[]);
    assert!(!out.status.success());
    // As if it had been submitted before the dashboard went away.
    let mut sweep = read_json(&dir.join("sweep.json"));
    sweep["cells"][0]["status"] = "running".into();
    sweep["cells"][0]["job_id"] = "protosac-00000000-x-1".into();
    std::fs::write(dir.join("sweep.json"), sweep.to_string()).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_protosac")).args(["sweep", "status"]).arg(&dir).output();
    let text = must_succeed(out.unwrap(), "sweep status with the dashboard away");
    assert!(text.contains("warning:") && text.contains(&address), "{text}");
    let cell = &read_json(&dir.join("sweep.json"))["cells"][0];
    assert_eq!(
        (&cell["status"], &cell["job_id"]),
        (&"running".into(), &"protosac-00000000-x-1".into()),
        "{cell:#}"
    );
}

#[test]
fn ctrl_c_stops_local_cells_resumably_and_the_same_command_finishes_them() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("sweep");
    let mut args = grid(&dir, 1500);
    args[4] = "sac".into();
    args[6] = "0".into();
    let mut sweep = protosac_command()
        .args(&args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let run_dir = dir.join("runs/Pendulum-v1-sac-default-seed0");
    wait_until("an episode of the cell", SWEEP_DEADLINE, || {
        std::fs::read_to_string(run_dir.join("monitor.csv")).is_ok_and(|t| t.lines().count() >= 2)
    });
    assert!(!run_dir.join("finished.json").exists(), "the cell finished before Ctrl-C");
    // SAFETY: SIGINT to the sweep this test started, as a terminal's Ctrl-C.
    unsafe { libc::kill(sweep.id() as libc::pid_t, libc::SIGINT) };
    let status = sweep.wait().unwrap();
    assert_eq!(status.code(), Some(130));
    let cell = &read_json(&dir.join("sweep.json"))["cells"][0];
    assert_eq!(cell["status"], "pending", "{cell:#}");
    assert_eq!(cell["exit_code"], 75, "{cell:#}");
    let stdout = std::fs::read_to_string(run_dir.join("stdout.log")).unwrap();
    assert!(stdout.contains("interrupted at step"), "{stdout}");

    let text = must_succeed(run(&args, &[]), "the sweep after Ctrl-C");
    assert!(text.contains("all 1 cells done"), "{text}");
    let sweep = assert_all_done(&dir, 1);
    assert_eq!(sweep["cells"][0]["attempts"], 2);
}
