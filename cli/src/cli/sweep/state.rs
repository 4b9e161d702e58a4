//! What a cell's run directory says about it, whatever the backend: `finished.json` means done
//! (train writes it at the end of a run; for a distilled cell this module writes it once
//! `distill` exited 0), the last row of `evaluations.csv` is its latest evaluation. Also the
//! directory lock that keeps two sweep processes from writing one sweep.json, the time stamps
//! and the shell quoting the cluster backends share.

use anyhow::{Context, Result};
use inspector_core::explain::report::evaluations_csv::{self, EVALUATIONS_FILE};
use inspector_core::explain::sweep::{Cell, CellStatus, LatestEval, Sweep, FINISHED_FILE};
use std::os::unix::io::AsRawFd;
use std::path::Path;

/// The model file a distilled cell's run directory ends with.
const DISTILLED_MODEL: &str = "agent.safetensors";

/// An exclusive `flock` on `DIR/.sweep.lock`, held while a sweep process owns the directory.
pub struct Lock(#[allow(dead_code)] std::fs::File);

impl Lock {
    /// The lock, or `None` when another process holds it.
    pub fn take(root: &Path) -> Result<Option<Lock>> {
        let path = root.join(".sweep.lock");
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .with_context(|| format!("opening {}", path.display()))?;
        // SAFETY: flock on a descriptor this function owns; released when the file closes.
        let got = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } == 0;
        Ok(got.then_some(Lock(file)))
    }
}

/// Updates every cell from its run directory: its latest evaluation, and done when
/// `finished.json` is there and no job of it is in the backend (a queued or running cell is
/// the backend's to end: it still has logs to fetch, an exit status to record).
pub fn refresh_from_disk(sweep: &mut Sweep, root: &Path) -> Result<()> {
    for c in &mut sweep.cells {
        let dir = c.run_dir(root);
        if let Some(e) = latest_eval(&dir.join(EVALUATIONS_FILE)) {
            c.latest_eval = Some(e);
        }
        let in_backend = matches!(c.status, CellStatus::Queued | CellStatus::Running);
        if !in_backend && c.status != CellStatus::Done && dir.join(FINISHED_FILE).is_file() {
            c.status = CellStatus::Done;
            c.exit_code.get_or_insert(0);
            c.finished.get_or_insert_with(now);
        }
    }
    Ok(())
}

/// A cell's job ended with `exit_code` (`None`: the backend could not say): done when its run
/// directory shows a finished run, failed otherwise. A distilled cell whose `distill` exited 0
/// gets its `finished.json` here.
pub fn job_ended(c: &mut Cell, root: &Path, exit_code: Option<i32>) -> Result<()> {
    let dir = c.run_dir(root);
    c.exit_code = exit_code;
    c.finished = Some(now());
    if c.steps.is_none() && exit_code == Some(0) && dir.join(DISTILLED_MODEL).is_file() {
        write_distilled_finished(c, &dir)?;
    }
    c.status = if dir.join(FINISHED_FILE).is_file() { CellStatus::Done } else { CellStatus::Failed };
    Ok(())
}

/// `finished.json` for a distilled cell, in train's layout: the checkpoint's step, no target
/// steps (a distillation has none) and no evaluation of its own (distill printed one).
fn write_distilled_finished(c: &Cell, dir: &Path) -> Result<()> {
    let model = dir.join(DISTILLED_MODEL);
    let config = inspector_core::checkpoint::read_config(&model)?;
    let teacher = c.command.iter().skip_while(|a| *a != "--teacher").nth(1).cloned();
    let finished = serde_json::json!({
        "step": config.step,
        "target_steps": null,
        "checkpoint": DISTILLED_MODEL,
        "eval": null,
        "wall_seconds": null,
        "train_seconds": null,
        "distilled_from": teacher,
    });
    write_atomic(&dir.join(FINISHED_FILE), &serde_json::to_string_pretty(&finished)?)
}

/// Writes `path` through a temporary file renamed over it.
pub fn write_atomic(path: &Path, text: &str) -> Result<()> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("file");
    let tmp = path.with_file_name(format!(".{name}.{}.tmp", std::process::id()));
    std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))
}

/// A pending or queued cell whose dependency failed cannot run: it fails too (a later sweep
/// resubmits both).
pub fn fail_broken_dependencies(sweep: &mut Sweep) {
    let failed: Vec<String> =
        sweep.cells.iter().filter(|c| c.status == CellStatus::Failed).map(|c| c.name.clone()).collect();
    for c in &mut sweep.cells {
        let broken = c.depends_on.as_ref().is_some_and(|d| failed.contains(d));
        if broken && c.status == CellStatus::Pending {
            c.status = CellStatus::Failed;
            c.finished = Some(now());
        }
    }
}

/// Whether `c`'s dependency (if any) is done.
pub fn dependency_done(sweep: &Sweep, c: &Cell) -> bool {
    match &c.depends_on {
        None => true,
        Some(d) => sweep.cell(d).is_some_and(|d| d.status == CellStatus::Done),
    }
}

/// One line of the failure list: the cell, why, and where its logs are.
pub fn failure_line(c: &Cell, root: &Path) -> String {
    let dir = c.run_dir(root);
    let why = match (c.exit_code, &c.depends_on) {
        (Some(75), _) => "interrupted (exit 75), resumable".to_string(),
        (Some(code), _) => format!("exit status {code}"),
        (None, Some(d)) if c.job_id.is_none() => format!("not run: {d} failed"),
        (None, _) => "ended without finishing (exit status unknown)".to_string(),
    };
    let job = c.job_id.as_deref().map(|j| format!(", job {j}")).unwrap_or_default();
    format!(
        "  {}: {why}{job}; logs {} {}",
        c.name,
        dir.join("stdout.log").display(),
        dir.join("stderr.log").display()
    )
}

/// The last whole row of an evaluations.csv, read by the report's reader (the one the dashboard
/// uses too); nothing while there is none, and nothing from a malformed file (its row is no
/// number to show: `protosac report --sweep` names the file and line).
fn latest_eval(path: &Path) -> Option<LatestEval> {
    let row = evaluations_csv::latest(path).ok()??;
    Some(LatestEval { step: row.step, mean: row.mean, std: row.std })
}

/// Now as RFC 3339 in UTC, to the second.
pub fn now() -> String {
    crate::cli::utc::rfc3339(std::time::SystemTime::now())
}

/// `args` as one POSIX shell command line, each word single-quoted where it needs it.
pub fn shell_line(args: &[String]) -> String {
    args.iter()
        .map(|a| {
            if !a.is_empty() && a.chars().all(|c| c.is_ascii_alphanumeric() || "-_./=:,+@%".contains(c)) {
                a.clone()
            } else {
                format!("'{}'", a.replace('\'', r"'\''"))
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latest_eval_takes_no_number_from_a_malformed_row() {
        let dir = std::env::temp_dir().join(format!("sweep-latest-eval-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(EVALUATIONS_FILE);
        let header = evaluations_csv::CSV_HEADER;
        std::fs::write(&path, format!("{header}\n1000,-200.5,0,1,1.0,0.1,-200.5,200\n")).unwrap();
        assert_eq!(latest_eval(&path), Some(LatestEval { step: 1000, mean: -200.5, std: 0.0 }));
        // Its mean is not its returns' mean, then a row cut to three fields.
        for bad in ["1000,-5,0,1,1.0,0.1,-200.5,200", "1000,-5,0"] {
            std::fs::write(&path, format!("{header}\n{bad}\n")).unwrap();
            assert_eq!(latest_eval(&path), None, "{bad}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
