//! The run's plain-text logs: `monitor.csv` (SB3's `Monitor`) and `prototype_events.jsonl`.
//! Like every log, a failed write warns and training goes on.

use crate::train::agent::AgentEvent;
use std::io::Write;
use std::path::Path;

/// `monitor.csv` in SB3's `Monitor` layout (`r,l,t`: return, length, seconds since start),
/// appended per episode. A failed write warns once and the file is dropped.
pub(super) struct Monitor {
    file: Option<std::fs::File>,
}

impl Monitor {
    pub fn open(path: &Path) -> Self {
        let fresh = !path.exists();
        let file = std::fs::OpenOptions::new().create(true).append(true).open(path).and_then(|mut f| {
            if fresh {
                writeln!(f, "r,l,t")?;
            }
            Ok(f)
        });
        match file {
            Ok(f) => Self { file: Some(f) },
            Err(e) => {
                eprintln!("warning: not writing {}: {e}", path.display());
                Self { file: None }
            }
        }
    }

    pub fn episode(&mut self, ret: f64, len: usize, t: f64) {
        if let Some(f) = &mut self.file {
            if let Err(e) = writeln!(f, "{ret:.6},{len},{t:.3}") {
                eprintln!("warning: stopped writing monitor.csv: {e}");
                self.file = None;
            }
        }
    }
}

/// Appends one event to `prototype_events.jsonl`.
pub(super) fn log_event(path: &Path, event: &AgentEvent) {
    let line = match serde_json::to_string(event) {
        Ok(l) => l,
        Err(_) => return,
    };
    let result = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .and_then(|mut f| writeln!(f, "{line}"));
    if let Err(e) = result {
        eprintln!("warning: could not log a prototype event to {}: {e}", path.display());
    }
}

/// Makes the run directory read as one run when it continues from step `step` with
/// `episodes` episodes done (an exact resume, or 0 and 0 for a fresh start): drops the rows a
/// run killed after that step had written beyond it (monitor.csv episodes past `episodes`,
/// evaluations.csv rows and prototype_events.jsonl lines of a later step). Files are
/// rewritten atomically; a file that cannot be read is left as it is, with a warning.
pub(super) fn truncate_after(out_dir: &Path, step: u64, episodes: u64) {
    let keep = |name: &str, keep_line: &dyn Fn(usize, &str) -> bool| {
        let path = out_dir.join(name);
        let Ok(text) = std::fs::read_to_string(&path) else { return };
        let kept: String = text
            .lines()
            .enumerate()
            .filter(|(i, l)| keep_line(*i, l))
            .map(|(_, l)| format!("{l}\n"))
            .collect();
        if kept.len() != text.len() {
            if let Err(e) = crate::checkpoint::write_atomic(&path, kept.as_bytes()) {
                eprintln!("warning: could not drop the rows after step {step} from {}: {e}", path.display());
            }
        }
    };
    // Line 0 is the header; episode k (1-based) is line k.
    keep("monitor.csv", &|i, _| i as u64 <= episodes);
    let row_step = |l: &str| l.split(',').next().and_then(|s| s.parse::<u64>().ok());
    keep("evaluations.csv", &|i, l| i == 0 || row_step(l).is_some_and(|s| s <= step));
    let event_step =
        |l: &str| serde_json::from_str::<serde_json::Value>(l).ok().and_then(|v| v["step"].as_u64());
    keep("prototype_events.jsonl", &|_, l| event_step(l).is_some_and(|s| s <= step));
}
