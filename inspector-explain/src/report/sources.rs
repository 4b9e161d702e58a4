//! What a report is asked for: the checkpoints to report on (named, or found under a
//! directory, with unique ids) and the options of the computation, checked against the limits
//! of the metrics they are passed to.

use crate::error::{ExplainError, Result};
use crate::fidelity::MAX_EPISODES as MAX_FIDELITY_EPISODES;
use crate::pruning::MAX_EPISODES as MAX_PRUNING_EPISODES;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A checkpoint to report on and the id it is shown under.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ModelSource {
    pub id: String,
    pub path: PathBuf,
}

/// What to compute.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReportOptions {
    /// Episodes of the evaluation and of the fidelity metrics.
    pub episodes: usize,
    /// Episodes per k of the pruning sweep (`None`: no sweep).
    pub pruning_episodes: Option<usize>,
    /// Episode i is reset with seed `seed + i` (as everywhere: [`crate::evaluate`]).
    pub seed: u64,
    /// Prototypes shown with image and Gaussian, by τ descending.
    pub top: usize,
    pub title: String,
}

impl ReportOptions {
    /// Checks the options against the limits of the functions they are passed to.
    pub fn validate(&self) -> Result<()> {
        if self.episodes == 0 || self.episodes > MAX_FIDELITY_EPISODES {
            return Err(ExplainError::invalid(format!(
                "episodes must be between 1 and {MAX_FIDELITY_EPISODES} (the fidelity limit), got {}",
                self.episodes
            )));
        }
        if let Some(e) = self.pruning_episodes {
            if e == 0 || e > MAX_PRUNING_EPISODES {
                return Err(ExplainError::invalid(format!(
                    "pruning episodes must be between 1 and {MAX_PRUNING_EPISODES}, got {e}"
                )));
            }
        }
        Ok(())
    }
}

/// The checkpoints of `dir`: every `*.safetensors` below it, sorted, skipping `checkpoints/`
/// folders (a run's intermediate checkpoints; name those with a model path to include them).
pub fn discover(dir: &Path) -> Result<Vec<PathBuf>> {
    fn walk(d: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
        let entries = std::fs::read_dir(d).map_err(|e| ExplainError::io(d, e))?;
        for e in entries {
            let e = e.map_err(|e| ExplainError::io(d, e))?;
            let p = e.path();
            let ft = e.file_type().map_err(|e| ExplainError::io(&p, e))?;
            if ft.is_dir() {
                if p.file_name().is_some_and(|n| n != "checkpoints") {
                    walk(&p, out)?;
                }
            } else if p.extension().is_some_and(|x| x == "safetensors") {
                out.push(p);
            }
        }
        Ok(())
    }
    if !dir.is_dir() {
        return Err(ExplainError::invalid(format!("{} is not a directory", dir.display())));
    }
    let mut out = Vec::new();
    walk(dir, &mut out)?;
    out.sort();
    Ok(out)
}

/// Makes ids unique in order: a repeated id gets `#2`, `#3`, ….
pub fn dedup_ids(sources: &mut [ModelSource]) {
    let mut seen = std::collections::HashMap::<String, usize>::new();
    for s in sources.iter_mut() {
        let n = seen.entry(s.id.clone()).or_insert(0);
        *n += 1;
        if *n > 1 {
            s.id = format!("{}#{n}", s.id);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn repeated_ids_get_a_number() {
        let mut s = vec![
            ModelSource { id: "a".into(), path: "1".into() },
            ModelSource { id: "a".into(), path: "2".into() },
            ModelSource { id: "b".into(), path: "3".into() },
        ];
        dedup_ids(&mut s);
        assert_eq!(s.iter().map(|s| s.id.as_str()).collect::<Vec<_>>(), ["a", "a#2", "b"]);
    }

    #[test]
    fn options_are_checked_against_the_metric_limits() {
        let mut o =
            ReportOptions { episodes: 30, pruning_episodes: Some(30), seed: 0, top: 4, title: String::new() };
        assert!(o.validate().is_ok());
        o.pruning_episodes = Some(MAX_PRUNING_EPISODES + 1);
        assert!(o.validate().unwrap_err().to_string().contains("pruning episodes"));
        o.pruning_episodes = None;
        o.episodes = 0;
        assert!(o.validate().is_err());
    }
}
