//! What a waiting sweep shows: the counts (pending, queued, running, done, failed) and each
//! cell's status and latest evaluation, live on a terminal (indicatif), one line per change
//! otherwise (a log file, CI); and the same table for `protosac sweep status`.

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use inspector_core::explain::sweep::{Cell, CellStatus, Sweep};
use std::collections::HashMap;
use std::io::IsTerminal;
use std::path::Path;

pub struct Progress {
    live: Option<(MultiProgress, ProgressBar, Vec<ProgressBar>)>,
    /// Off a terminal: what was last printed per cell.
    seen: HashMap<String, String>,
}

impl Progress {
    pub fn new(sweep: &Sweep, root: &Path) -> Progress {
        if !std::io::stderr().is_terminal() {
            eprintln!("sweep {}: {} cells", root.display(), sweep.cells.len());
            return Progress { live: None, seen: HashMap::new() };
        }
        let multi = MultiProgress::with_draw_target(ProgressDrawTarget::stderr());
        let style = ProgressStyle::with_template("{spinner} {prefix:.bold} {msg}").expect("valid template");
        let header = multi.add(ProgressBar::new_spinner().with_style(style.clone()));
        header.set_prefix(format!("sweep {}", root.display()));
        let width = sweep.cells.iter().map(|c| c.name.len()).max().unwrap_or(0);
        let cells = sweep
            .cells
            .iter()
            .map(|c| {
                let bar = multi.add(ProgressBar::new_spinner().with_style(style.clone()));
                bar.set_prefix(format!("{:width$}", c.name));
                bar
            })
            .collect();
        Progress { live: Some((multi, header, cells)), seen: HashMap::new() }
    }

    pub fn update(&mut self, sweep: &Sweep) {
        match &self.live {
            Some((_, header, bars)) => {
                header.set_message(counts(sweep));
                header.tick();
                for (c, bar) in sweep.cells.iter().zip(bars) {
                    bar.set_message(cell_line(c));
                    bar.tick();
                }
            }
            None => {
                let mut changed = false;
                for c in &sweep.cells {
                    let line = cell_line(c);
                    if self.seen.get(&c.name) != Some(&line) {
                        eprintln!("{}: {line}", c.name);
                        self.seen.insert(c.name.clone(), line);
                        changed = true;
                    }
                }
                if changed {
                    eprintln!("sweep: {}", counts(sweep));
                }
            }
        }
    }

    pub fn finish(&mut self) {
        if let Some((multi, header, bars)) = self.live.take() {
            header.finish_and_clear();
            for b in bars {
                b.finish_and_clear();
            }
            let _ = multi.clear();
        }
    }
}

fn count(sweep: &Sweep, s: CellStatus) -> usize {
    sweep.cells.iter().filter(|c| c.status == s).count()
}

/// `1 pending, 2 queued, 1 running, 3 done, 0 failed`.
pub fn counts(sweep: &Sweep) -> String {
    [CellStatus::Pending, CellStatus::Queued, CellStatus::Running, CellStatus::Done, CellStatus::Failed]
        .iter()
        .map(|&s| format!("{} {}", count(sweep, s), s.as_str()))
        .collect::<Vec<_>>()
        .join(", ")
}

fn eval_text(c: &Cell) -> String {
    match (&c.latest_eval, c.steps) {
        (Some(e), _) => format!("eval {:.1} ± {:.1} at step {}", e.mean, e.std, e.step),
        // A distillation has no evaluations.csv (distill prints its own evaluation).
        (None, None) => format!("distilled from {}", c.depends_on.as_deref().unwrap_or("?")),
        (None, Some(_)) => "no evaluation yet".into(),
    }
}

fn cell_line(c: &Cell) -> String {
    let job = c.job_id.as_deref().map(|j| format!(" (job {j})")).unwrap_or_default();
    format!("{}{job}, {}", c.status.as_str(), eval_text(c))
}

/// The whole table, as `protosac sweep status` prints it.
pub fn table(sweep: &Sweep) -> String {
    let rows: Vec<[String; 5]> = sweep
        .cells
        .iter()
        .map(|c| {
            [
                c.name.clone(),
                c.status.as_str().to_string(),
                c.job_id.clone().unwrap_or_else(|| "-".into()),
                c.attempts.to_string(),
                eval_text(c),
            ]
        })
        .collect();
    let header = ["cell", "status", "job", "attempts", "latest evaluation"].map(String::from);
    let mut widths = [0usize; 5];
    for r in rows.iter().chain(std::iter::once(&header)) {
        for (w, v) in widths.iter_mut().zip(r) {
            *w = (*w).max(v.chars().count());
        }
    }
    let line = |r: &[String; 5]| {
        let mut s = String::new();
        for (k, (v, w)) in r.iter().zip(widths).enumerate() {
            if k + 1 == r.len() {
                s.push_str(v);
            } else {
                s.push_str(&format!("{v:w$}  "));
            }
        }
        s.trim_end().to_string() + "\n"
    };
    let kind = sweep.backend.get("kind").and_then(|k| k.as_str()).unwrap_or("local");
    let mut out = format!("{} cells on {kind}: {}\n", sweep.cells.len(), counts(sweep));
    out.push_str(&line(&header));
    for r in &rows {
        out.push_str(&line(r));
    }
    out
}
