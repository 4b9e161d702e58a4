//! The sweep directories under the models directory (`protosac sweep --out DIR` writes
//! `DIR/sweep.json` and one run directory per cell), read by the registry's watcher so the
//! dashboard can list a sweep's runs grouped by cell while they train: each cell's status
//! (sweep.json's, or `done` once the run wrote `finished.json`), its latest evaluation (the last
//! row of its `evaluations.csv`) and the ids of its loaded models. Everything here runs on the
//! watcher's blocking thread; handlers only serialise the result. A file that cannot be read or
//! parsed is reported in the listing (the last good sweep.json keeps being shown), never fatal.

use inspector_explain::sweep::{CellStatus, LatestEval, Sweep, FINISHED_FILE, SWEEP_FILE};
use serde::Serialize;
use std::collections::BTreeMap;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Component, Path, PathBuf};
use std::sync::Arc;
use std::time::SystemTime;

/// A file's (size, mtime): re-read only when it changes.
pub type Stamp = (u64, SystemTime);

/// How much of the end of an `evaluations.csv` is read for its last row (a row holds every
/// episode's return and length, ~40 bytes per episode).
const TAIL_BYTES: u64 = 256 << 10;
/// How much of its start is read for the header line.
const HEADER_BYTES: u64 = 4 << 10;
/// The name of a run's evaluation log (inspector-core's `train/evaluation.rs` writes it).
pub const EVALUATIONS_FILE: &str = "evaluations.csv";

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

/// The last complete row of an evaluations.csv as (step, mean, std), by the header's column
/// names; `None` before the first evaluation. A trailing line without its newline (a row being
/// written) is ignored.
pub fn last_evaluation(path: &Path) -> Result<Option<LatestEval>, String> {
    let what = |e: std::io::Error| format!("{}: {e}", path.display());
    let mut f = std::fs::File::open(path).map_err(what)?;
    let len = f.metadata().map_err(what)?.len();
    let mut head = Vec::new();
    (&mut f).take(HEADER_BYTES).read_to_end(&mut head).map_err(what)?;
    let Some(end) = head.iter().position(|b| *b == b'\n') else {
        return Ok(None); // not even a whole header yet
    };
    let header = String::from_utf8_lossy(&head[..end]);
    let columns: Vec<&str> = header.trim_end_matches('\r').split(',').collect();
    let column = |name: &str| {
        columns
            .iter()
            .position(|c| *c == name)
            .ok_or_else(|| format!("{}: no `{name}` column in its header `{header}`", path.display()))
    };
    let (step_at, mean_at, std_at) = (column("step")?, column("mean")?, column("std")?);
    let start = len.saturating_sub(TAIL_BYTES).max(end as u64 + 1);
    f.seek(SeekFrom::Start(start)).map_err(what)?;
    let mut tail = Vec::new();
    f.take(len - start).read_to_end(&mut tail).map_err(what)?;
    let Some(last_newline) = tail.iter().rposition(|b| *b == b'\n') else {
        return if start == end as u64 + 1 {
            Ok(None) // only the header and perhaps a row still being written
        } else {
            Err(format!("{}: its last row is longer than {TAIL_BYTES} bytes", path.display()))
        };
    };
    let complete = &tail[..last_newline];
    let line_start = complete.iter().rposition(|b| *b == b'\n').map(|i| i + 1);
    if line_start.is_none() && start != end as u64 + 1 {
        return Err(format!("{}: its last row is longer than {TAIL_BYTES} bytes", path.display()));
    }
    let row = String::from_utf8_lossy(&complete[line_start.unwrap_or(0)..]);
    let row = row.trim_end_matches('\r');
    if row.is_empty() {
        return Ok(None);
    }
    let fields: Vec<&str> = row.split(',').collect();
    if fields.len() != columns.len() {
        return Err(format!(
            "{}: its last row has {} fields, its header {}: a malformed row",
            path.display(),
            fields.len(),
            columns.len()
        ));
    }
    let field = |at: usize, name: &str| -> Result<&str, String> {
        fields
            .get(at)
            .copied()
            .ok_or_else(|| format!("{}: its last row has no `{name}`: `{row}`", path.display()))
    };
    let number = |at: usize, name: &str| -> Result<f64, String> {
        let v = field(at, name)?;
        v.trim()
            .parse::<f64>()
            .map_err(|_| format!("{}: `{name}` of its last row is `{v}`, not a number", path.display()))
    };
    let step = field(step_at, "step")?;
    let step = step
        .trim()
        .parse::<u64>()
        .map_err(|_| format!("{}: `step` of its last row is `{step}`, not a step count", path.display()))?;
    Ok(Some(LatestEval { step, mean: number(mean_at, "mean")?, std: number(std_at, "std")? }))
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
            previous => match Sweep::read(&dir) {
                Ok(s) => (Some(Arc::new(s)), None),
                Err(e) => (previous.and_then(|r| r.sweep.clone()), Some(relative(e.to_string()))),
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
        let one = format!("{h}100,-1200.5,30.25,2,1.0,0.1,-1170 -1230,200 200\n");
        let want = Some(LatestEval { step: 100, mean: -1200.5, std: 30.25 });
        assert_eq!(last_evaluation(&csv(d.path(), &one)).unwrap(), want);
        // A row still being written (no newline yet) is not read.
        assert_eq!(last_evaluation(&csv(d.path(), &format!("{one}200,-90"))).unwrap(), want);
        let two = format!("{one}200,-900,10,2,2.0,0.1,-890 -910,200 200\n");
        assert_eq!(last_evaluation(&csv(d.path(), &two)).unwrap().unwrap().step, 200);
        let bad = format!("{h}x,1,2,2,1,1,1 1,1 1\n");
        assert!(last_evaluation(&csv(d.path(), &bad)).unwrap_err().contains("`step` of its last row is `x`"));
        let short = format!("{h}300,1,2\n");
        assert!(last_evaluation(&csv(d.path(), &short)).unwrap_err().contains("3 fields, its header 8"));
        let no_mean = "step,std\n1,2\n";
        assert!(last_evaluation(&csv(d.path(), no_mean)).unwrap_err().contains("no `mean` column"));
    }

    #[test]
    fn a_long_file_is_read_from_its_tail() {
        let d = tempfile::tempdir().unwrap();
        let mut text = String::from("step,mean,std,episodes,time,eval_seconds,returns,lengths\n");
        let returns = vec!["-100.0"; 30].join(" ");
        for step in 1..=5000u64 {
            text.push_str(&format!("{step},-{step}.5,1.5,30,1,1,{returns},1\n"));
        }
        let got = last_evaluation(&csv(d.path(), &text)).unwrap().unwrap();
        assert_eq!(got, LatestEval { step: 5000, mean: -5000.5, std: 1.5 });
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
