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
