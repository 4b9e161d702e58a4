//! The sweep directories under the models directory (`protosac sweep --out DIR` writes
//! `DIR/sweep.json` and one run directory per cell), read by the registry's watcher so the
//! dashboard can list a sweep's runs grouped by cell while they train: each cell's status
//! (sweep.json's, or `done` once the run wrote `finished.json`), its latest evaluation (the last
//! row of its `evaluations.csv`) and the ids of its loaded models. Everything here runs on the
//! watcher's blocking thread; handlers only serialise the result. A file that cannot be read or
//! parsed is reported in the listing (the last good sweep.json keeps being shown), never fatal.

use inspector_explain::report::evaluations_csv::{self, EVALUATIONS_FILE};
use inspector_explain::sweep::{CellStatus, LatestEval, Sweep, FINISHED_FILE, SWEEP_FILE};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Component, Path, PathBuf};
use std::sync::Arc;
use std::time::SystemTime;

/// A file's (size, mtime): re-read only when it changes.
pub type Stamp = (u64, SystemTime);

/// The largest sweep.json read (a grid of thousands of cells is a few MiB); a bigger one is
/// refused with its size rather than read, so a huge or endless file cannot exhaust memory.
pub const MAX_SWEEP_FILE_BYTES: u64 = 16 << 20;

/// One sweep as `GET /api/sweeps` lists it.
#[derive(Clone, Debug, Serialize)]
pub struct SweepView {
    /// The sweep directory under the models directory, `/`-separated (`.` for the directory itself).
    pub dir: String,
    /// Why sweep.json cannot be read right now (null when it can). The cells are then those of
    /// the last version that could be read (`serving_previous`), or none.
    pub error: Option<String>,
    pub serving_previous: bool,
    pub protosac_version: Option<String>,
    /// The backend's kind and options, as sweep.json has them.
    pub backend: Option<serde_json::Value>,
    pub grid: Option<inspector_explain::sweep::Grid>,
    /// Cells per status (the status shown, below).
    pub counts: BTreeMap<&'static str, usize>,
    pub cells: Vec<CellView>,
}

/// One cell of a sweep.
#[derive(Clone, Debug, Serialize)]
pub struct CellView {
    pub name: String,
    pub env: String,
    pub algo: String,
    pub variant: String,
    pub seed: u64,
    /// Its run directory, relative to the sweep directory.
    pub dir: String,
    /// `done` once the run directory has `finished.json`, otherwise sweep.json's status.
    pub status: CellStatus,
    /// The status sweep.json records (the sweep process updates it on its own schedule).
    pub recorded_status: CellStatus,
    /// Whether the run directory has `finished.json`.
    pub finished_file: bool,
    pub depends_on: Option<String>,
    pub job_id: Option<String>,
    pub attempts: u32,
    pub exit_code: Option<i32>,
    pub started: Option<String>,
    pub finished: Option<String>,
    /// The last complete row of the run's evaluations.csv, else sweep.json's `latest_eval`.
    pub latest_eval: Option<LatestEval>,
    /// `evaluations.csv`, `sweep.json` or null: where `latest_eval` came from.
    pub latest_eval_source: Option<&'static str>,
    /// Why the cell's files could not be read (its run directory or evaluations.csv).
    pub error: Option<String>,
    /// The ids of its models the server has loaded.
    pub models: CellModels,
}

/// A cell's loaded models, by role.
#[derive(Clone, Debug, Default, Serialize)]
pub struct CellModels {
    /// `agent.safetensors`: the final (or latest written) model.
    #[serde(rename = "final")]
    pub final_model: Option<String>,
    /// `best.safetensors`: the best periodic evaluation so far.
    pub best: Option<String>,
    /// `checkpoints/step_N.safetensors`, by step ascending.
    pub checkpoints: Vec<String>,
}

/// Where a model sits in a sweep (the `sweep` and `cell` of its `/api/models` summary).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Membership {
    pub sweep: String,
    pub cell: String,
}

/// What one scan read, kept so that the next scan re-reads only files that changed.
#[derive(Default)]
pub struct SweepCache {
    /// Per sweep directory (relative).
    files: BTreeMap<PathBuf, SweepRead>,
    /// Per evaluations.csv (absolute): its stamp and what its last row said.
    evals: BTreeMap<PathBuf, (Stamp, Result<Option<LatestEval>, String>)>,
}

/// What a sweep.json said when last read: the last good parse, and why it cannot be read now.
struct SweepRead {
    stamp: Stamp,
    sweep: Option<Arc<Sweep>>,
    error: Option<String>,
}

/// The sweeps of one scan: their views, each model's membership, and the cache for the next.
pub struct SweepScan {
    pub views: Vec<Arc<SweepView>>,
    pub membership: BTreeMap<String, Membership>,
    pub cache: SweepCache,
}

fn stamp_of(path: &Path) -> Option<Stamp> {
    let meta = std::fs::metadata(path).ok()?;
    meta.is_file().then(|| (meta.len(), meta.modified().unwrap_or(SystemTime::UNIX_EPOCH)))
}

fn slash(p: &Path) -> String {
    let s = p.components().map(|c| c.as_os_str().to_string_lossy()).collect::<Vec<_>>().join("/");
    if s.is_empty() {
        ".".into()
    } else {
        s
    }
}

/// A cell's `dir` must stay inside the sweep directory: relative, without `..`.
fn safe_relative(dir: &Path) -> bool {
    !dir.as_os_str().is_empty()
        && dir.components().all(|c| matches!(c, Component::Normal(_) | Component::CurDir))
}

/// The last complete row of an evaluations.csv as (step, mean, std), `None` before the first
/// evaluation, read by the report's own reader (`report::evaluations_csv::latest`: the header,
/// the fields, the mean against its returns; a row still being written left out), which
/// `protosac sweep` reads its progress with too, so the three never disagree on a row.
pub fn last_evaluation(path: &Path) -> Result<Option<LatestEval>, String> {
    let row = evaluations_csv::latest(path).map_err(|e| e.to_string())?;
    Ok(row.map(|r| LatestEval { step: r.step, mean: r.mean, std: r.std }))
}

/// Reads and parses `file` (a sweep.json) with the watcher's own reader: only a regular file
/// (a FIFO or a symlink to `/dev/zero` named sweep.json is refused, never read), opened
/// non-blocking, at most [`MAX_SWEEP_FILE_BYTES`]; errors name `file`.
fn read_sweep(file: &Path) -> Result<Sweep, String> {
    let bytes = crate::registry::read_regular_file(file, MAX_SWEEP_FILE_BYTES, "for a sweep file")
        .map_err(|e| format!("{}: {e}", file.display()))?;
    let text =
        std::str::from_utf8(&bytes).map_err(|e| format!("{}: not UTF-8 text ({e})", file.display()))?;
    Sweep::from_json(text, file).map_err(|e| e.to_string())
}

/// The step of a `checkpoints/step_N` model (for ordering), else None.
fn checkpoint_step(file: &Path) -> Option<u64> {
    file.file_stem()?.to_str()?.strip_prefix("step_")?.parse().ok()
}

/// Reads every sweep directory in `sweep_dirs` (relative to `root`), re-reading only the files
/// whose stamp changed since `old`, and ties the loaded models (`models`: id → file relative to
/// `root`) to their cells.
pub fn scan_sweeps(
    root: &Path,
    sweep_dirs: &[PathBuf],
    models: &[(String, PathBuf)],
    old: &SweepCache,
) -> SweepScan {
    // Messages name files relative to the models directory, as the ids do.
    let prefix = format!("{}/", root.display());
    let relative = |e: String| e.replace(&prefix, "");
    let mut cache = SweepCache::default();
    let mut views = Vec::new();
    let mut membership = BTreeMap::new();
    for rel in sweep_dirs {
        let dir = root.join(rel);
        let file = dir.join(SWEEP_FILE);
        let stamp = stamp_of(&file).unwrap_or((0, SystemTime::UNIX_EPOCH));
        let (sweep, error) = match old.files.get(rel) {
            Some(r) if r.stamp == stamp => (r.sweep.clone(), r.error.clone()),
            previous => match read_sweep(&file) {
                Ok(s) => (Some(Arc::new(s)), None),
                Err(e) => (previous.and_then(|r| r.sweep.clone()), Some(relative(e))),
            },
        };
        cache.files.insert(rel.clone(), SweepRead { stamp, sweep: sweep.clone(), error: error.clone() });
        let sweep_id = slash(rel);
        let mut view = SweepView {
            dir: sweep_id.clone(),
            serving_previous: error.is_some() && sweep.is_some(),
            error,
            protosac_version: sweep.as_ref().map(|s| s.protosac_version.clone()),
            backend: sweep.as_ref().map(|s| s.backend.clone()),
            grid: sweep.as_ref().map(|s| s.grid.clone()),
            counts: BTreeMap::new(),
            cells: Vec::new(),
        };
        for cell in sweep.iter().flat_map(|s| s.cells.iter()) {
            let mut v = CellView {
                name: cell.name.clone(),
                env: cell.env.clone(),
                algo: cell.algo.clone(),
                variant: cell.variant.clone(),
                seed: cell.seed,
                dir: slash(&cell.dir),
                status: cell.status,
                recorded_status: cell.status,
                finished_file: false,
                depends_on: cell.depends_on.clone(),
                job_id: cell.job_id.clone(),
                attempts: cell.attempts,
                exit_code: cell.exit_code,
                started: cell.started.clone(),
                finished: cell.finished.clone(),
                latest_eval: cell.latest_eval.clone(),
                latest_eval_source: cell.latest_eval.as_ref().map(|_| "sweep.json"),
                error: None,
                models: CellModels::default(),
            };
            if !safe_relative(&cell.dir) {
                v.error = Some(format!(
                    "its dir `{}` is not a path inside the sweep directory; its files are not read",
                    cell.dir.display()
                ));
            } else {
                let run = cell.run_dir(&dir);
                v.finished_file = run.join(FINISHED_FILE).is_file();
                if v.finished_file {
                    v.status = CellStatus::Done;
                }
                let csv = run.join(EVALUATIONS_FILE);
                if let Some(st) = stamp_of(&csv) {
                    let read = match old.evals.get(&csv) {
                        Some((old_st, r)) if *old_st == st => r.clone(),
                        _ => last_evaluation(&csv).map_err(relative),
                    };
                    match &read {
                        Ok(Some(e)) => {
                            v.latest_eval = Some(e.clone());
                            v.latest_eval_source = Some(EVALUATIONS_FILE);
                        }
                        Ok(None) => {}
                        Err(e) => v.error = Some(e.clone()),
                    }
                    cache.evals.insert(csv, (st, read));
                }
                let run_rel = rel.join(&cell.dir);
                let mut checkpoints = Vec::new();
                for (id, file) in models {
                    let Ok(inside) = file.strip_prefix(&run_rel) else { continue };
                    membership
                        .insert(id.clone(), Membership { sweep: sweep_id.clone(), cell: cell.name.clone() });
                    let parts: Vec<_> = inside.iter().map(|p| p.to_string_lossy()).collect();
                    match parts.as_slice() {
                        [f] if f == "agent.safetensors" => v.models.final_model = Some(id.clone()),
                        [f] if f == "best.safetensors" => v.models.best = Some(id.clone()),
                        [d, _] if d == "checkpoints" => {
                            checkpoints.push((checkpoint_step(inside).unwrap_or(u64::MAX), id.clone()))
                        }
                        _ => {}
                    }
                }
                checkpoints.sort();
                v.models.checkpoints = checkpoints.into_iter().map(|(_, id)| id).collect();
            }
            *view.counts.entry(v.status.as_str()).or_default() += 1;
            view.cells.push(v);
        }
        views.push(Arc::new(view));
    }
    SweepScan { views, membership, cache }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn csv(dir: &Path, text: &str) -> PathBuf {
        let p = dir.join(EVALUATIONS_FILE);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn the_last_complete_row_is_the_latest_evaluation() {
        let d = tempfile::tempdir().unwrap();
        let h = "step,mean,std,episodes,time,eval_seconds,returns,lengths\n";
        assert_eq!(last_evaluation(&csv(d.path(), "step,me")).unwrap(), None);
        assert_eq!(last_evaluation(&csv(d.path(), h)).unwrap(), None);
        let one = format!("{h}100,-1200.5,30.25,2,1.000,0.100,-1170.25 -1230.75,200 200\n");
        let want = Some(LatestEval { step: 100, mean: -1200.5, std: 30.25 });
        assert_eq!(last_evaluation(&csv(d.path(), &one)).unwrap(), want);
        // A row still being written (no newline yet) is not read.
        assert_eq!(last_evaluation(&csv(d.path(), &format!("{one}200,-90"))).unwrap(), want);
        let two = format!("{one}200,-900,10,2,2.000,0.100,-890 -910,200 200\n");
        assert_eq!(last_evaluation(&csv(d.path(), &two)).unwrap().unwrap().step, 200);
        // The report's reader decides what a row is: a bad one is an error, never a number.
        let bad = format!("{h}x,1,2,2,1,1,1 1,1 1\n");
        assert!(last_evaluation(&csv(d.path(), &bad)).unwrap_err().contains("`step` is `x`"));
        let short = format!("{h}300,1,2\n");
        assert!(last_evaluation(&csv(d.path(), &short)).unwrap_err().contains("3 fields"));
    }

    #[test]
    fn cell_dirs_stay_inside_the_sweep() {
        assert!(safe_relative(Path::new("runs/a")));
        assert!(!safe_relative(Path::new("../a")));
        assert!(!safe_relative(Path::new("/etc")));
        assert!(!safe_relative(Path::new("runs/../../a")));
        assert!(!safe_relative(Path::new("")));
    }
}
