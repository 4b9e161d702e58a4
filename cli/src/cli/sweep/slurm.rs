//! `--backend slurm`: the cells as Slurm job arrays, submitted with `sbatch --parsable` and
//! tracked with `squeue` (and `sacct` where the cluster keeps accounting; without it `sacct`
//! answers "accounting storage is disabled" and the exit status the job script wrote into the
//! run directory says how a task ended). One array task per cell; its task id is the cell's
//! position in sweep.json, and the task reads its command from the array's index file by
//! `$SLURM_ARRAY_TASK_ID`. Shared-PW-Net cells go in a second array, `--dependency=aftercorr:`
//! on the SAC array (same task ids), so each starts when its own SAC task succeeded.
//!
//! Preemption: `--requeue` and `--signal=B:USR1@LEAD`. On USR1 (the time limit is near) the
//! script passes the signal to `train`, which checkpoints and exits 75, and requeues the task;
//! on `scontrol requeue`, `scancel` or preemption Slurm sends SIGTERM to every process of the
//! job itself, `train` checkpoints and exits 75, and Slurm requeues (or cancels) it. A requeued
//! task runs the same command, which continues the run (`--resume auto`).

use anyhow::{Context, Result};
use inspector_core::explain::sweep::{CellStatus, Sweep};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use super::state;

/// The file an array task writes its command's exit status into (its run directory).
const EXIT_FILE: &str = "exit_code";

pub struct Slurm {
    root: PathBuf,
    partition: Option<String>,
    time: Option<String>,
    cpus_per_task: u32,
    gpus: Option<u32>,
    account: Option<String>,
    extra: Vec<String>,
    template: Option<PathBuf>,
    signal_lead: u32,
    jobs: Option<usize>,
    warned: bool,
    /// Tasks that left squeue after an interruption (exit 75), and since when: see `poll`.
    vanished: HashMap<String, Instant>,
}

/// How long a task that exited 75 may be missing from squeue before its cell counts as
/// ended: a task that requeues itself (or is requeued) leaves the listing for a moment.
const REQUEUE_GRACE: Duration = Duration::from_secs(20);

impl Slurm {
    pub fn new(a: &super::BackendArgs, root: &Path) -> Result<Slurm> {
        for line in &a.slurm_extra {
            anyhow::ensure!(
                line.trim_start().starts_with("#SBATCH"),
                "--slurm-extra `{line}`: a job script header line starts with `#SBATCH`"
            );
        }
        if let Some(t) = &a.slurm_template {
            std::fs::read_to_string(t).with_context(|| format!("--slurm-template {}", t.display()))?;
        }
        let cpus_per_task = a.slurm_cpus_per_task.unwrap_or(1);
        anyhow::ensure!(cpus_per_task >= 1, "--slurm-cpus-per-task must be at least 1");
        anyhow::ensure!(a.jobs != Some(0), "--jobs must be at least 1");
        Ok(Slurm {
            root: root.to_path_buf(),
            partition: a.slurm_partition.clone(),
            time: a.slurm_time.clone(),
            cpus_per_task,
            gpus: a.slurm_gpus,
            account: a.slurm_account.clone(),
            extra: a.slurm_extra.clone(),
            template: a.slurm_template.clone(),
            signal_lead: a.slurm_signal_lead,
            jobs: a.jobs,
            warned: false,
            vanished: HashMap::new(),
        })
    }

    /// The job script's header: ours, then `--slurm-extra`, then the template's lines.
    fn header(&self, tasks: &[usize]) -> Result<String> {
        let list: Vec<String> = tasks.iter().map(usize::to_string).collect();
        let throttle = self.jobs.map(|j| format!("%{j}")).unwrap_or_default();
        let logs = self.root.join("slurm");
        let mut h = vec![
            "#!/bin/bash".to_string(),
            "#SBATCH --job-name=protosac-sweep".into(),
            format!("#SBATCH --array={}{throttle}", list.join(",")),
            // The cells' own output goes to their run directories; this file keeps what
            // Slurm itself says about the task (requeues, time limits).
            format!("#SBATCH --output={}/%A_%a.out", logs.display()),
            "#SBATCH --open-mode=append".into(),
            "#SBATCH --ntasks=1".into(),
            format!("#SBATCH --cpus-per-task={}", self.cpus_per_task),
            "#SBATCH --requeue".into(),
            format!("#SBATCH --signal=B:USR1@{}", self.signal_lead),
        ];
        if let Some(p) = &self.partition {
            h.push(format!("#SBATCH --partition={p}"));
        }
        if let Some(t) = &self.time {
            h.push(format!("#SBATCH --time={t}"));
        }
        if let Some(g) = self.gpus {
            h.push(format!("#SBATCH --gpus-per-task={g}"));
        }
        if let Some(a) = &self.account {
            h.push(format!("#SBATCH --account={a}"));
        }
        h.extend(self.extra.iter().cloned());
        if let Some(t) = &self.template {
            let text =
                std::fs::read_to_string(t).with_context(|| format!("--slurm-template {}", t.display()))?;
            h.extend(text.lines().filter(|l| !l.starts_with("#!")).map(str::to_string));
        }
        Ok(h.join("\n") + "\n")
    }

    /// Writes an array's index file and script and submits it; returns the array's job id.
    fn submit_array(
        &self,
        sweep: &Sweep,
        tasks: &[(usize, usize)],
        dependency: Option<&str>,
    ) -> Result<String> {
        let dir = self.root.join("slurm");
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let n = std::fs::read_dir(&dir)?
            .filter(|e| e.as_ref().is_ok_and(|e| e.path().extension().is_some_and(|x| x == "sh")))
            .count();
        let index = dir.join(format!("array-{n}.tsv"));
        let script = dir.join(format!("array-{n}.sh"));
        let mut lines = String::new();
        for &(task, k) in tasks {
            let c = &sweep.cells[k];
            let kind = if c.steps.is_some() { "train" } else { "distill" };
            lines.push_str(&format!("{task}\t{}\t{kind}\t{}\n", c.name, state::shell_line(&c.command)));
        }
        state::write_atomic(&index, &lines)?;
        // A task that ends before its script runs (cancelled or failed in the queue) writes no
        // exit status: an earlier attempt's must not be read as its own.
        for &(_, k) in tasks {
            let file = sweep.cells[k].run_dir(&self.root).join(EXIT_FILE);
            match std::fs::remove_file(&file) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                    return Err(e).with_context(|| format!("removing {}", file.display()))
                }
                _ => {}
            }
        }
        let task_ids: Vec<usize> = tasks.iter().map(|t| t.0).collect();
        let body = BODY
            .replace("@SWEEP_DIR@", &state::shell_line(&[self.root.display().to_string()]))
            .replace("@INDEX@", &state::shell_line(&[index.display().to_string()]));
        state::write_atomic(&script, &(self.header(&task_ids)? + &body))?;
        let mut cmd = Command::new("sbatch");
        cmd.arg("--parsable");
        if let Some(d) = dependency {
            cmd.arg(format!("--dependency={d}"));
        }
        let out = cmd.arg(&script).output().context("running sbatch (is Slurm installed and on PATH?)")?;
        anyhow::ensure!(
            out.status.success(),
            "sbatch {}: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr).trim()
        );
        // `--parsable` prints `JOBID` or `JOBID;CLUSTER`.
        let text = String::from_utf8_lossy(&out.stdout);
        let id = text.trim().split(';').next().unwrap_or("").to_string();
        anyhow::ensure!(!id.is_empty(), "sbatch printed no job id for {}", script.display());
        Ok(id)
    }

    /// `squeue`'s state and reason of each of these array jobs' tasks (`JOB_TASK` → (state,
    /// reason)); `None` when squeue could not be asked.
    fn squeue(&mut self, arrays: &[String]) -> Option<HashMap<String, (String, String)>> {
        let out =
            Command::new("squeue").args(["-h", "-r", "-o", "%i|%T|%r", "-j", &arrays.join(",")]).output();
        let out = match out {
            Ok(o) => o,
            Err(e) => return self.warn(format!("squeue: {e}")),
        };
        let stderr = String::from_utf8_lossy(&out.stderr);
        // Every job gone from the queue: squeue says so rather than print nothing.
        if !out.status.success() && !stderr.contains("Invalid job id") {
            return self.warn(format!("squeue: {}", stderr.trim()));
        }
        let text = String::from_utf8_lossy(&out.stdout);
        Some(
            text.lines()
                .filter_map(|l| {
                    let mut f = l.split('|').map(|x| x.trim().to_string());
                    Some((f.next()?, (f.next()?, f.next().unwrap_or_default())))
                })
                .collect(),
        )
    }

    fn warn<T>(&mut self, what: String) -> Option<T> {
        if !self.warned {
            eprintln!("warning: {what} (trying again)");
            self.warned = true;
        }
        None
    }
}

/// The exit status `sacct` recorded for a job, where the cluster keeps accounting.
fn sacct_exit(job: &str) -> Option<i32> {
    let out = Command::new("sacct").args(["-n", "-X", "-P", "-j", job, "-o", "ExitCode"]).output().ok()?;
    if !out.status.success() {
        return None; // "Slurm accounting storage is disabled"
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let code = text.lines().next()?.split(':').next()?.trim().parse().ok()?;
    Some(code)
}

/// The job script's body: find this task's cell, run its command with its output in the run
/// directory, pass USR1 on, record the exit status, requeue itself after a USR1 checkpoint.
const BODY: &str = r#"set -u
sweep_dir=@SWEEP_DIR@
index=@INDEX@
line=$(awk -F'\t' -v t="$SLURM_ARRAY_TASK_ID" '$1 == t { print; exit }' "$index")
IFS=$'\t' read -r task name kind cmd <<<"$line"
if [ -z "${name:-}" ]; then
  echo "protosac sweep: no cell for array task $SLURM_ARRAY_TASK_ID in $index" >&2
  exit 2
fi
run="$sweep_dir/runs/$name"
mkdir -p "$run"
rm -f "$run/exit_code"
echo "== $(date -u +%FT%TZ) slurm job ${SLURM_ARRAY_JOB_ID}_${SLURM_ARRAY_TASK_ID} (id $SLURM_JOB_ID, restart ${SLURM_RESTART_COUNT:-0}) on $(hostname)" >>"$run/stderr.log"
resume_from=$(ls -t "$run"/checkpoints/*.state.safetensors 2>/dev/null | head -n 1)
[ -n "$resume_from" ] && echo "== resuming from $resume_from" >>"$run/stderr.log"
eval "argv=($cmd)"
requeue=0
child=
# The time limit is near (--signal=B:USR1@LEAD reaches this shell only): train checkpoints
# and exits 75, and the task requeues itself below.
trap 'requeue=1; [ "$kind" = train ] && [ -n "$child" ] && kill -USR1 "$child" 2>/dev/null' USR1
# scancel, scontrol requeue and preemption signal every process of the job: train gets its
# SIGTERM from Slurm, and this shell only waits for it to save.
trap ':' TERM
"${argv[@]}" >>"$run/stdout.log" 2>>"$run/stderr.log" &
child=$!
while kill -0 "$child" 2>/dev/null; do wait "$child"; done
wait "$child"
rc=$?
echo "$rc" >"$run/.exit_code.tmp" && mv -f "$run/.exit_code.tmp" "$run/exit_code"
if [ "$rc" = 75 ] && [ "$requeue" = 1 ]; then
  echo "== $(date -u +%FT%TZ) checkpointed before the time limit: requeueing" >>"$run/stderr.log"
  scontrol requeue "$SLURM_JOB_ID"
fi
exit "$rc"
"#;

/// A squeue state as a cell status: waiting in the queue, or holding the node.
fn status_of(state: &str) -> CellStatus {
    match state {
        "PENDING" | "REQUEUED" | "REQUEUE_HOLD" | "REQUEUE_FED" | "CONFIGURING" | "RESV_DEL_HOLD" => {
            CellStatus::Queued
        }
        _ => CellStatus::Running,
    }
}

impl super::Backend for Slurm {
    fn threads_per_cell(&self) -> u32 {
        self.cpus_per_task
    }

    fn options(&self) -> serde_json::Value {
        serde_json::json!({
            "kind": "slurm", "partition": self.partition, "time": self.time,
            "cpus_per_task": self.cpus_per_task, "gpus": self.gpus, "account": self.account,
            "extra": self.extra, "template": self.template, "signal_lead": self.signal_lead,
            "jobs": self.jobs,
        })
    }

    fn submit(&mut self, sweep: &mut Sweep) -> Result<()> {
        // Cells that can start now: the training cells, and distillations whose SAC is done.
        let ready: Vec<(usize, usize)> = (0..sweep.cells.len())
            .filter(|&k| {
                let c = &sweep.cells[k];
                c.status == CellStatus::Pending && state::dependency_done(sweep, c)
            })
            .map(|k| (k, k))
            .collect();
        if !ready.is_empty() {
            let job = self.submit_array(sweep, &ready, None)?;
            for &(task, k) in &ready {
                mark_queued(&mut sweep.cells[k], format!("{job}_{task}"));
            }
        }
        // Distillations whose SAC task is in the queue: one array per SAC array, each task
        // with its SAC task's id, `aftercorr` on that array.
        let mut by_array: BTreeMap<String, Vec<(usize, usize)>> = BTreeMap::new();
        for (k, c) in sweep.cells.iter().enumerate() {
            let Some(dep) = c.depends_on.as_ref().and_then(|d| sweep.cell(d)) else { continue };
            if c.status != CellStatus::Pending
                || !matches!(dep.status, CellStatus::Queued | CellStatus::Running)
            {
                continue;
            }
            let Some((job, task)) = dep.job_id.as_deref().and_then(|j| j.split_once('_')) else { continue };
            let Ok(task) = task.parse::<usize>() else { continue };
            by_array.entry(job.to_string()).or_default().push((task, k));
        }
        for (job, tasks) in by_array {
            let id = self.submit_array(sweep, &tasks, Some(&format!("aftercorr:{job}")))?;
            for &(task, k) in &tasks {
                mark_queued(&mut sweep.cells[k], format!("{id}_{task}"));
            }
        }
        Ok(())
    }

    fn poll(&mut self, sweep: &mut Sweep) -> Result<()> {
        let active: Vec<usize> = (0..sweep.cells.len())
            .filter(|&k| matches!(sweep.cells[k].status, CellStatus::Queued | CellStatus::Running))
            .filter(|&k| sweep.cells[k].job_id.is_some())
            .collect();
        if active.is_empty() {
            return Ok(());
        }
        let mut arrays: Vec<String> = active
            .iter()
            .filter_map(|&k| sweep.cells[k].job_id.as_deref()?.split('_').next().map(str::to_string))
            .collect();
        arrays.sort();
        arrays.dedup();
        let Some(queue) = self.squeue(&arrays) else { return Ok(()) };
        self.warned = false;
        let failed: Vec<String> =
            sweep.cells.iter().filter(|c| c.status == CellStatus::Failed).map(|c| c.name.clone()).collect();
        for k in active {
            let c = &mut sweep.cells[k];
            let job = c.job_id.clone().expect("active cells have job ids");
            match queue.get(&job) {
                Some((s, reason)) => {
                    self.vanished.remove(&job);
                    // A queued task whose SAC task failed would wait for ever (aftercorr).
                    if c.depends_on.as_ref().is_some_and(|d| failed.contains(d)) {
                        let _ = Command::new("scancel").arg(&job).status();
                        state::job_ended(c, &self.root, None)?;
                        continue;
                    }
                    // Its SAC task ended unsuccessfully once (it may have been resubmitted and
                    // succeeded since, as another task): this task can never start, so it goes
                    // back to pending, and is submitted again after the SAC cell as it is now.
                    if reason == "DependencyNeverSatisfied" {
                        let _ = Command::new("scancel").arg(&job).status();
                        c.status = CellStatus::Pending;
                        c.job_id = None;
                        continue;
                    }
                    let status = status_of(s);
                    if status == CellStatus::Running && c.status != CellStatus::Running {
                        c.started = Some(state::now());
                    }
                    c.status = status;
                }
                None => {
                    let file = c.run_dir(&self.root).join(EXIT_FILE);
                    let code = std::fs::read_to_string(&file)
                        .ok()
                        .and_then(|t| t.trim().parse().ok())
                        .or_else(|| sacct_exit(&job));
                    // Interrupted: the task may be between its end and its requeue (the Slurm
                    // test once saw a self-requeued task marked failed), so it counts as ended
                    // only when it stays away.
                    if code == Some(75) {
                        let since = *self.vanished.entry(job.clone()).or_insert_with(Instant::now);
                        if since.elapsed() < REQUEUE_GRACE {
                            continue;
                        }
                    }
                    self.vanished.remove(&job);
                    state::job_ended(c, &self.root, code)?;
                }
            }
        }
        Ok(())
    }

    fn needs_waiting_to_submit(&self, _sweep: &Sweep) -> bool {
        false // dependencies are Slurm's
    }

    fn interrupt(&mut self, _sweep: &mut Sweep) -> Result<()> {
        Ok(())
    }

    fn interrupted_note(&self, root: &Path) -> String {
        format!(
            "stopped waiting; the cells go on in Slurm (`protosac sweep status {}`, squeue)",
            root.display()
        )
    }
}

fn mark_queued(c: &mut inspector_core::explain::sweep::Cell, job: String) {
    c.job_id = Some(job);
    c.status = CellStatus::Queued;
    c.attempts += 1;
    c.exit_code = None;
    c.started = None;
    c.finished = None;
}
