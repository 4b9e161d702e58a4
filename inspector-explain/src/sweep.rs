//! `sweep.json`, the file a `protosac sweep` directory is described by: its grid, the backend it
//! was handed to, and one entry per cell (env × algo × variant × seed) with the exact command,
//! the backend's job id and the status. One typed schema, torch-free, for the three readers:
//! the sweep command (cli), `protosac report --sweep` and the server's dashboard.
//! Normative description: docs/sweeps.md.

use crate::error::{ExplainError, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The file's name inside a sweep directory.
pub const SWEEP_FILE: &str = "sweep.json";
/// The schema version this crate reads and writes.
pub const SWEEP_VERSION: u32 = 1;
/// Written by `protosac train` at the normal end of a run (and by the sweep for a distilled
/// cell once `distill` succeeded): its presence means the run is done.
pub const FINISHED_FILE: &str = "finished.json";

/// A whole `sweep.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sweep {
    pub version: u32,
    /// The `protosac` version that wrote the file.
    pub protosac_version: String,
    pub grid: Grid,
    /// The backend's kind (`local`, `slurm`, `ray`) and its options, as the backend writes them.
    pub backend: serde_json::Value,
    pub cells: Vec<Cell>,
}

/// What the sweep was asked for; cells are its expansion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Grid {
    pub envs: Vec<String>,
    pub algos: Vec<String>,
    pub seeds: Vec<u64>,
    pub variants: Vec<String>,
    /// `--steps` as given (`"1500"`, `"paper"`), or `None` for the env's default budget.
    pub steps: Option<String>,
    /// `--hp KEY=VALUE` overrides, in order.
    #[serde(default)]
    pub hp: Vec<String>,
}

/// Where a cell stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CellStatus {
    /// Not submitted yet (or waiting for the cell it depends on).
    Pending,
    /// Submitted, not started.
    Queued,
    Running,
    Done,
    Failed,
}

impl CellStatus {
    pub fn as_str(self) -> &'static str {
        match self {
            CellStatus::Pending => "pending",
            CellStatus::Queued => "queued",
            CellStatus::Running => "running",
            CellStatus::Done => "done",
            CellStatus::Failed => "failed",
        }
    }
}

/// The last row of a cell's evaluations.csv, for the progress display.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LatestEval {
    pub step: u64,
    pub mean: f64,
    pub std: f64,
}

/// One run of the grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    /// Stable and filesystem-safe: [`cell_name`].
    pub name: String,
    pub env: String,
    /// `protosac`, `sac` or `shared_pw_net`.
    pub algo: String,
    /// `default`, `no-orth`, `no-ent` or `prototypes=N`.
    pub variant: String,
    pub seed: u64,
    /// The run directory, relative to the sweep directory (`runs/<name>`).
    pub dir: PathBuf,
    /// Env steps of a training cell (`None` for a distilled one).
    pub steps: Option<u64>,
    /// The exact argv the backend runs.
    pub command: Vec<String>,
    /// A Shared-PW-Net cell: its seed's SAC cell, which must be done first.
    #[serde(default)]
    pub depends_on: Option<String>,
    /// The backend's id: a Slurm `ARRAYJOB_TASK`, a Ray submission id, a local pid.
    #[serde(default)]
    pub job_id: Option<String>,
    pub status: CellStatus,
    #[serde(default)]
    pub attempts: u32,
    #[serde(default)]
    pub exit_code: Option<i32>,
    #[serde(default)]
    pub latest_eval: Option<LatestEval>,
    /// RFC 3339 times.
    #[serde(default)]
    pub started: Option<String>,
    #[serde(default)]
    pub finished: Option<String>,
}

impl Cell {
    /// The run directory under the sweep directory `root`.
    pub fn run_dir(&self, root: &Path) -> PathBuf {
        root.join(&self.dir)
    }
}

/// A cell's stable name: `{env}-{algo}-{variant}-seed{seed}`, the variant without `=`
/// (`prototypes=10` → `prototypes10`) so that the name is a plain directory name.
pub fn cell_name(env: &str, algo: &str, variant: &str, seed: u64) -> String {
    let variant: String = variant.chars().filter(|c| *c != '=').collect();
    format!("{env}-{algo}-{variant}-seed{seed}")
}

impl Sweep {
    /// Reads `dir/sweep.json`, refusing another schema version with a message that says which.
    pub fn read(dir: &Path) -> Result<Sweep> {
        let path = dir.join(SWEEP_FILE);
        let text = std::fs::read_to_string(&path).map_err(|e| ExplainError::io(&path, e))?;
        Self::from_json(&text, &path)
    }

    /// Parses the text of a sweep.json read elsewhere (the server reads it with its own limits);
    /// `path` only names it in errors.
    pub fn from_json(text: &str, path: &Path) -> Result<Sweep> {
        let sweep: Sweep = serde_json::from_str(text)
            .map_err(|e| ExplainError::invalid(format!("{}: not a sweep file: {e}", path.display())))?;
        if sweep.version != SWEEP_VERSION {
            return Err(ExplainError::invalid(format!(
                "{}: sweep file version {}, this build reads version {SWEEP_VERSION}",
                path.display(),
                sweep.version
            )));
        }
        // A hand-edited file: every cell must still say what it runs.
        if let Some(cell) = sweep.cells.iter().find(|c| c.command.is_empty()) {
            return Err(ExplainError::invalid(format!(
                "{}: cell `{}` has an empty command",
                path.display(),
                cell.name
            )));
        }
        Ok(sweep)
    }

    /// Writes `dir/sweep.json` atomically (a temporary file renamed over it), so a reader or a
    /// crash never sees half a file and the previous version survives a failed write.
    pub fn write(&self, dir: &Path) -> Result<()> {
        let path = dir.join(SWEEP_FILE);
        let tmp = dir.join(format!(".{SWEEP_FILE}.{}.tmp", std::process::id()));
        let text = serde_json::to_string_pretty(self).expect("a sweep serialises");
        std::fs::write(&tmp, text.as_bytes()).map_err(|e| ExplainError::io(&tmp, e))?;
        std::fs::rename(&tmp, &path).map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            ExplainError::io(&path, e)
        })
    }

    pub fn cell(&self, name: &str) -> Option<&Cell> {
        self.cells.iter().find(|c| c.name == name)
    }
}

/// Whether `dir` is a sweep directory (holds a `sweep.json`).
pub fn is_sweep_dir(dir: &Path) -> bool {
    dir.join(SWEEP_FILE).is_file()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_plain_directory_names() {
        assert_eq!(
            cell_name("Pendulum-v1", "protosac", "prototypes=10", 2),
            "Pendulum-v1-protosac-prototypes10-seed2"
        );
        assert_eq!(cell_name("Hopper-v5", "sac", "default", 0), "Hopper-v5-sac-default-seed0");
    }

    #[test]
    fn a_sweep_round_trips_and_other_versions_are_refused() {
        let dir = std::env::temp_dir().join(format!("sweep-schema-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let sweep = Sweep {
            version: SWEEP_VERSION,
            protosac_version: "0.1.0".into(),
            grid: Grid {
                envs: vec!["Pendulum-v1".into()],
                algos: vec!["sac".into()],
                seeds: vec![0],
                variants: vec!["default".into()],
                steps: Some("1500".into()),
                hp: vec![],
            },
            backend: serde_json::json!({"kind": "local", "jobs": 2}),
            cells: vec![Cell {
                name: cell_name("Pendulum-v1", "sac", "default", 0),
                env: "Pendulum-v1".into(),
                algo: "sac".into(),
                variant: "default".into(),
                seed: 0,
                dir: "runs/Pendulum-v1-sac-default-seed0".into(),
                steps: Some(1500),
                command: vec!["protosac".into(), "train".into()],
                depends_on: None,
                job_id: None,
                status: CellStatus::Pending,
                attempts: 0,
                exit_code: None,
                latest_eval: None,
                started: None,
                finished: None,
            }],
        };
        sweep.write(&dir).unwrap();
        assert_eq!(Sweep::read(&dir).unwrap(), sweep);
        let mut other = serde_json::to_value(&sweep).unwrap();
        other["version"] = 2.into();
        std::fs::write(dir.join(SWEEP_FILE), other.to_string()).unwrap();
        let err = Sweep::read(&dir).unwrap_err().to_string();
        assert!(err.contains("version 2"), "{err}");
        // A hand-edited cell without a command is refused, not run.
        let mut empty = serde_json::to_value(&sweep).unwrap();
        empty["cells"][0]["command"] = serde_json::json!([]);
        std::fs::write(dir.join(SWEEP_FILE), empty.to_string()).unwrap();
        let err = Sweep::read(&dir).unwrap_err().to_string();
        assert!(err.contains("Pendulum-v1-sac-default-seed0") && err.contains("empty command"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
