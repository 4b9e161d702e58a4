//! `evaluations.csv`, a run's periodic evaluations (one row per evaluation during training):
//! its header, the row the trainer writes (`inspector_core::train::evaluation` calls
//! [`format_row`]) and the strict reader the sweep report takes its learning curves from. Writer
//! and reader live together so the layout is defined once. The reader refuses anything it
//! cannot read exactly (a truncated row, a non-number, a count that does not match) with the
//! file and line, rather than make a number up.

use crate::error::{ExplainError, Result};
use crate::evaluate::Evaluation;
use std::path::Path;

/// The file's name inside a run directory.
pub const EVALUATIONS_FILE: &str = "evaluations.csv";

/// The header: `time` is seconds since the run started (as `monitor.csv`), `eval_seconds` what
/// the evaluation took, and `returns` / `lengths` hold every episode's, space-separated, in seed
/// order.
pub const CSV_HEADER: &str = "step,mean,std,episodes,time,eval_seconds,returns,lengths";

/// Columns of [`CSV_HEADER`].
const COLUMNS: usize = 8;

/// How far a row's `mean` may be from the mean of its own `returns` (relative, with 1 as the
/// smallest scale): the writer prints both exactly (shortest round-trip form), so only a
/// corrupted row differs by more than rounding.
const MEAN_TOLERANCE: f64 = 1e-9;

/// One row (one evaluation), as written.
#[derive(Clone, Debug, PartialEq)]
pub struct EvaluationRow {
    /// Env steps of training when it ran.
    pub step: u64,
    /// Mean and population std of the episodes' returns.
    pub mean: f64,
    pub std: f64,
    pub episodes: usize,
    /// Seconds since the run started, and what the evaluation took.
    pub time: f64,
    pub eval_seconds: f64,
    pub returns: Vec<f64>,
    pub lengths: Vec<usize>,
}

/// A run's evaluations as the final model's history: rows in step order, each step once.
#[derive(Clone, Debug, PartialEq)]
pub struct Evaluations {
    pub rows: Vec<EvaluationRow>,
    /// Rows dropped because a later row went back to their step or before it: a run resumed
    /// from a checkpoint older than its last evaluation evaluates those steps again, and the
    /// continuation (which the final model descends from) is kept.
    pub superseded: usize,
}

/// The line the trainer appends for `e` (without the newline): `run_seconds` since the run
/// started, the evaluation took `eval_seconds`. Floats in Rust's shortest round-trip form, so
/// [`parse`] reads back exactly the numbers written.
pub fn format_row(e: &Evaluation, run_seconds: f64, eval_seconds: f64) -> String {
    let join = |v: Vec<String>| v.join(" ");
    format!(
        "{},{},{},{},{:.3},{:.3},{},{}",
        e.step,
        e.mean,
        e.std,
        e.episodes,
        run_seconds,
        eval_seconds,
        join(e.returns.iter().map(f64::to_string).collect()),
        join(e.lengths.iter().map(usize::to_string).collect()),
    )
}

/// Reads `path` ([`parse`]).
pub fn read(path: &Path) -> Result<Evaluations> {
    let text = std::fs::read_to_string(path).map_err(|e| ExplainError::io(path, e))?;
    parse(&text, path)
}

/// The most bytes [`latest`] reads of an evaluations.csv (a 1M-step run evaluated every 5,000
/// steps with 30 episodes writes about 200 KiB).
pub const MAX_LATEST_BYTES: u64 = 16 << 20;

/// The last complete row of a run's evaluations.csv (`None` before the first evaluation), for
/// a sweep's progress display and the dashboard: every whole line read as [`parse`] reads it,
/// a trailing line without its newline (a row still being written) left out. A file over
/// [`MAX_LATEST_BYTES`] is refused rather than read in part.
pub fn latest(path: &Path) -> Result<Option<EvaluationRow>> {
    use std::io::Read;
    let f = std::fs::File::open(path).map_err(|e| ExplainError::io(path, e))?;
    let len = f.metadata().map_err(|e| ExplainError::io(path, e))?.len();
    if len > MAX_LATEST_BYTES {
        return Err(ExplainError::invalid(format!(
            "{}: {len} bytes, more than the {MAX_LATEST_BYTES} read for its latest row",
            path.display()
        )));
    }
    let mut bytes = Vec::new();
    f.take(MAX_LATEST_BYTES).read_to_end(&mut bytes).map_err(|e| ExplainError::io(path, e))?;
    let Some(last_newline) = bytes.iter().rposition(|b| *b == b'\n') else {
        return Ok(None); // not even a whole header yet
    };
    let text = std::str::from_utf8(&bytes[..=last_newline])
        .map_err(|e| ExplainError::invalid(format!("{}: not UTF-8 text ({e})", path.display())))?;
    Ok(parse(text, path)?.rows.pop())
}

/// Parses the text of an evaluations.csv; `path` only names it in errors (`path:line: …`).
pub fn parse(text: &str, path: &Path) -> Result<Evaluations> {
    let err = |line: usize, what: String| ExplainError::invalid(format!("{}:{line}: {what}", path.display()));
    if text.is_empty() {
        return Err(err(1, format!("empty file (expected the header `{CSV_HEADER}`)")));
    }
    // The trainer writes whole lines with their newline in one write: a last line without one
    // was cut short, and its last number may be a prefix of the one written.
    if !text.ends_with('\n') {
        let n = text.lines().count();
        return Err(err(n, "the last line has no newline: the file was cut short (truncated row)".into()));
    }
    let mut lines = text.lines().enumerate().map(|(k, l)| (k + 1, l.strip_suffix('\r').unwrap_or(l)));
    let (_, header) = lines.next().expect("not empty");
    if header != CSV_HEADER {
        return Err(err(1, format!("header `{header}`, expected `{CSV_HEADER}`")));
    }
    let mut rows: Vec<EvaluationRow> = Vec::new();
    let mut superseded = 0;
    for (n, line) in lines {
        let row = parse_row(line).map_err(|what| err(n, what))?;
        // A step at or before the last kept one starts a continuation (a resumed run): it
        // replaces the rows from that step on.
        let keep = rows.partition_point(|r| r.step < row.step);
        superseded += rows.len() - keep;
        rows.truncate(keep);
        rows.push(row);
    }
    Ok(Evaluations { rows, superseded })
}

fn parse_row(line: &str) -> std::result::Result<EvaluationRow, String> {
    let fields: Vec<&str> = line.split(',').collect();
    if fields.len() != COLUMNS {
        return Err(format!(
            "{} fields, expected {COLUMNS} ({CSV_HEADER}): a truncated or malformed row",
            fields.len()
        ));
    }
    fn num<T: std::str::FromStr>(name: &str, s: &str) -> std::result::Result<T, String> {
        s.trim().parse().map_err(|_| format!("`{name}` is `{s}`, not a number of the expected kind"))
    }
    let finite = |name: &str, s: &str| -> std::result::Result<f64, String> {
        let v: f64 = num(name, s)?;
        if v.is_finite() {
            Ok(v)
        } else {
            Err(format!("`{name}` is `{s}`, not a finite number"))
        }
    };
    let step: u64 = num("step", fields[0])?;
    let (mean, std) = (finite("mean", fields[1])?, finite("std", fields[2])?);
    let episodes: usize = num("episodes", fields[3])?;
    let (time, eval_seconds) = (finite("time", fields[4])?, finite("eval_seconds", fields[5])?);
    let returns: Vec<f64> =
        fields[6].split_whitespace().map(|v| finite("returns", v)).collect::<Result<_, _>>()?;
    let lengths: Vec<usize> =
        fields[7].split_whitespace().map(|v| num("lengths", v)).collect::<Result<_, _>>()?;
    if episodes == 0 {
        return Err("an evaluation of 0 episodes".into());
    }
    if returns.len() != episodes || lengths.len() != episodes {
        return Err(format!(
            "{episodes} episodes but {} returns and {} lengths (a truncated row?)",
            returns.len(),
            lengths.len()
        ));
    }
    let (of_returns, _) = crate::evaluate::mean_std(&returns);
    if (of_returns - mean).abs() > MEAN_TOLERANCE * mean.abs().max(1.0) {
        return Err(format!("`mean` is {mean} but its returns average {of_returns}"));
    }
    Ok(EvaluationRow { step, mean, std, episodes, time, eval_seconds, returns, lengths })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latest_is_the_last_whole_row_and_refuses_a_malformed_one() {
        let dir = std::env::temp_dir().join(format!("evaluations-latest-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(EVALUATIONS_FILE);
        let row = |step: u64, r: f64| {
            let e = Evaluation {
                step,
                mean: r,
                std: 0.0,
                episodes: 1,
                seed: 0,
                returns: vec![r],
                lengths: vec![200],
            };
            format_row(&e, 1.0, 0.1)
        };
        let write = |text: &str| std::fs::write(&path, text).unwrap();
        write(&CSV_HEADER[..10]);
        assert_eq!(latest(&path).unwrap(), None);
        write(&format!("{CSV_HEADER}\n"));
        assert_eq!(latest(&path).unwrap(), None);
        let (a, b) = (row(1000, -900.5), row(2000, -300.25));
        write(&format!("{CSV_HEADER}\n{a}\n{}", &b[..b.len() - 3]));
        assert_eq!(latest(&path).unwrap().map(|r| (r.step, r.mean)), Some((1000, -900.5)));
        write(&format!("{CSV_HEADER}\n{a}\n{b}\n"));
        assert_eq!(latest(&path).unwrap().map(|r| (r.step, r.mean)), Some((2000, -300.25)));
        // A mean that is not its returns' is no number to show.
        write(&format!("{CSV_HEADER}\n{a}\n{}\n", b.replacen("-300.25", "-3.25", 1)));
        assert!(latest(&path).unwrap_err().to_string().contains(":3:"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_written_row_reads_back_exactly() {
        let e = Evaluation {
            step: 1000,
            mean: -150.1234567890123,
            std: 0.0,
            episodes: 2,
            seed: 7,
            returns: vec![-150.1234567890123, -150.1234567890123],
            lengths: vec![200, 200],
        };
        let text = format!("{CSV_HEADER}\n{}\n", format_row(&e, 12.5, 0.25));
        let got = parse(&text, Path::new("e.csv")).unwrap();
        assert_eq!(got.superseded, 0);
        let r = &got.rows[0];
        assert_eq!((r.step, r.mean, r.std, r.episodes), (1000, e.mean, 0.0, 2));
        assert_eq!((r.time, r.eval_seconds), (12.5, 0.25));
        assert_eq!((&r.returns, &r.lengths), (&e.returns, &e.lengths));
    }
}
