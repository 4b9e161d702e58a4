//! What a report takes from `protosac sweep` directories (`protosac report --sweep DIR`): each
//! cell's state, the final model of each done cell (for Tables 2, 3 and 5) and the learning
//! curves of the done training cells (Figures 2, 6, 7). A cell counts as done when its run
//! directory has `finished.json` (the one sign that a run ended, as for the sweep itself);
//! every other cell is listed with its status, never left out in silence.

use super::curves::{aggregate, LearningCurve, SeedCurve, DEFAULT_VARIANT};
use super::evaluations_csv::{self, EVALUATIONS_FILE};
use super::sources::ModelSource;
use crate::config::Algo;
use crate::error::{ExplainError, Result};
use crate::model_id::model_id;
use crate::sweep::{CellStatus, LatestEval, Sweep, FINISHED_FILE};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The final model every done cell reports: its run's `agent.safetensors`.
const FINAL_MODEL: &str = "agent.safetensors";

/// One cell as the report lists it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CellRow {
    pub name: String,
    pub env: String,
    pub algo: String,
    pub variant: String,
    pub seed: u64,
    /// `done` when the run has finished.json; otherwise the status sweep.json gives.
    pub status: CellStatus,
    /// The id of its final model in `models` (done cells only).
    pub model: Option<String>,
    /// Evaluations in its learning curve (done training cells with an evaluations.csv).
    pub evaluations: Option<usize>,
    /// sweep.json's latest evaluation (what a cell still training has shown so far).
    pub latest_eval: Option<LatestEval>,
    /// Anything the row's reader should know: why it has no curve, a stale status.
    pub note: Option<String>,
}

/// One sweep directory's cells.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepReport {
    pub dir: String,
    pub cells: Vec<CellRow>,
}

impl SweepReport {
    /// How many cells are in each status, as "2 done, 1 running" (statuses with none left out).
    pub fn counts(&self) -> String {
        let all = [
            CellStatus::Done,
            CellStatus::Running,
            CellStatus::Queued,
            CellStatus::Pending,
            CellStatus::Failed,
        ];
        let parts: Vec<String> = all
            .iter()
            .filter_map(|s| {
                let n = self.cells.iter().filter(|c| c.status == *s).count();
                (n > 0).then(|| format!("{n} {}", s.as_str()))
            })
            .collect();
        parts.join(", ")
    }
}

/// A done cell's final model, with the variant it was trained as (so an ablation is never
/// averaged with the default).
#[derive(Clone, Debug, PartialEq)]
pub struct SweepModel {
    pub source: ModelSource,
    pub variant: String,
}

/// Everything a report takes from its sweeps.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SweepData {
    pub sweeps: Vec<SweepReport>,
    pub models: Vec<SweepModel>,
    pub curves: Vec<LearningCurve>,
}

/// A done training cell's evaluations, before grouping.
struct Seeded {
    /// The sweep directory it comes from (for errors).
    sweep: String,
    env: String,
    algo: Algo,
    variant: String,
    curve: SeedCurve,
}

/// Reads the sweeps in `dirs` (a directory named twice is read once). Errors name the file: a
/// missing or unreadable sweep.json, a done cell without its final model, a malformed
/// evaluations.csv (with its line).
pub fn read_sweeps(dirs: &[PathBuf]) -> Result<SweepData> {
    let mut seen: Vec<PathBuf> = Vec::new();
    let mut data = SweepData::default();
    let mut seeded: Vec<Seeded> = Vec::new();
    for dir in dirs {
        let canonical = dir.canonicalize().map_err(|e| ExplainError::io(dir, e))?;
        if seen.contains(&canonical) {
            continue;
        }
        seen.push(canonical);
        let sweep = Sweep::read(dir)?;
        let mut cells = Vec::with_capacity(sweep.cells.len());
        for cell in &sweep.cells {
            let run = cell.run_dir(dir);
            let algo: Algo = cell.algo.parse().map_err(|e| {
                ExplainError::invalid(format!(
                    "{}: cell {}: {e}",
                    dir.join(crate::sweep::SWEEP_FILE).display(),
                    cell.name
                ))
            })?;
            let mut row = CellRow {
                name: cell.name.clone(),
                env: cell.env.clone(),
                algo: cell.algo.clone(),
                variant: cell.variant.clone(),
                seed: cell.seed,
                status: cell.status,
                model: None,
                evaluations: None,
                latest_eval: cell.latest_eval.clone(),
                note: None,
            };
            let finished = run.join(FINISHED_FILE).is_file();
            if !finished {
                if cell.status == CellStatus::Done {
                    row.status = CellStatus::Running;
                    row.note =
                        Some(format!("sweep.json says done, but {} has no {FINISHED_FILE}", run.display()));
                }
                cells.push(row);
                continue;
            }
            if cell.status != CellStatus::Done {
                row.note = Some(format!(
                    "sweep.json says {} (not refreshed since the run finished)",
                    cell.status.as_str()
                ));
            }
            row.status = CellStatus::Done;
            let model = run.join(FINAL_MODEL);
            if !model.is_file() {
                return Err(ExplainError::invalid(format!(
                    "cell {} is done ({} exists) but its final model {} is missing",
                    cell.name,
                    run.join(FINISHED_FILE).display(),
                    model.display()
                )));
            }
            let id = model_id(&model, Some(dir));
            row.model = Some(id.clone());
            data.models
                .push(SweepModel { source: ModelSource { id, path: model }, variant: cell.variant.clone() });
            let csv = run.join(EVALUATIONS_FILE);
            let no_curve = |why: &str| Some(why.to_string());
            if algo.is_distilled() {
                row.note = row.note.or_else(|| no_curve("distilled, not trained by RL: no learning curve"));
            } else if !csv.is_file() {
                row.note = row.note.or_else(|| {
                    no_curve(&format!(
                        "no {EVALUATIONS_FILE} (trained without periodic evaluation?): no learning curve"
                    ))
                });
            } else {
                let evals = evaluations_csv::read(&csv)?;
                if evals.superseded > 0 {
                    let s =
                        format!("{} evaluation(s) replaced by a resumed run's later ones", evals.superseded);
                    row.note = Some(match row.note.take() {
                        Some(n) => format!("{n}; {s}"),
                        None => s,
                    });
                }
                row.evaluations = Some(evals.rows.len());
                seeded.push(Seeded {
                    sweep: dir.display().to_string(),
                    env: cell.env.clone(),
                    algo,
                    variant: cell.variant.clone(),
                    curve: SeedCurve {
                        seed: cell.seed,
                        run: cell.name.clone(),
                        points: evals.rows.iter().map(|r| (r.step, r.mean)).collect(),
                    },
                });
            }
            cells.push(row);
        }
        data.sweeps.push(SweepReport { dir: dir.display().to_string(), cells });
    }
    data.curves = group(&seeded)?;
    Ok(data)
}

/// One curve per (env, algo, variant): envs in order of appearance, then SAC, ProtoSAC, … and
/// the default variant before the others (in order of appearance). A seed that two cells
/// have (two sweeps of the same grid, e.g. one on Slurm and one on Ray) is refused: the mean
/// and std over seeds take each seed once.
fn group(seeded: &[Seeded]) -> Result<Vec<LearningCurve>> {
    let mut envs: Vec<&str> = Vec::new();
    let mut variants: Vec<&str> = vec![DEFAULT_VARIANT];
    for s in seeded {
        if !envs.contains(&s.env.as_str()) {
            envs.push(&s.env);
        }
        if !variants.contains(&s.variant.as_str()) {
            variants.push(&s.variant);
        }
    }
    let rank = |s: &Seeded| {
        let e = envs.iter().position(|e| *e == s.env).expect("listed");
        let v = variants.iter().position(|v| *v == s.variant).expect("listed");
        (e, s.algo, v)
    };
    let mut keys: Vec<(usize, Algo, usize)> = seeded.iter().map(rank).collect();
    keys.sort();
    keys.dedup();
    keys.into_iter()
        .map(|key| {
            let mut group: Vec<&Seeded> = seeded.iter().filter(|s| rank(s) == key).collect();
            group.sort_by(|a, b| (a.curve.seed, &a.curve.run).cmp(&(b.curve.seed, &b.curve.run)));
            if let Some(w) = group.windows(2).find(|w| w[0].curve.seed == w[1].curve.seed) {
                return Err(ExplainError::invalid(format!(
                    "seed {} of {} {} {} is in two cells ({} in {}, {} in {}): a learning curve takes \
                     each seed once (report each sweep of the same grid on its own)",
                    w[0].curve.seed,
                    w[0].env,
                    w[0].algo,
                    w[0].variant,
                    w[0].curve.run,
                    w[0].sweep,
                    w[1].curve.run,
                    w[1].sweep
                )));
            }
            let first = group[0];
            let seeds: Vec<SeedCurve> = group.iter().map(|s| s.curve.clone()).collect();
            Ok(aggregate(&first.env, first.algo, &first.variant, &seeds))
        })
        .collect()
}

/// Whether `path` is a sweep directory the report can read (for a clearer error up front).
pub fn check_sweep_dir(path: &Path) -> Result<()> {
    if crate::sweep::is_sweep_dir(path) {
        Ok(())
    } else {
        Err(ExplainError::invalid(format!(
            "{} is not a sweep directory (no {} in it)",
            path.display(),
            crate::sweep::SWEEP_FILE
        )))
    }
}
