//! `protosac explain`, `eval` and `report` against broken checkpoints (issue 19, part 3): NaN/inf
//! tensors and inconsistent configs (tests/support/broken_checkpoints.rs, the same files the
//! server's tests feed `protosac-serve`) are refused before any work, with one `error:` line
//! naming the file and the problem, a non-zero exit and no panic; `report` writes nothing.
//! `report --models DIR` skips such a file with a warning and reports the rest.

use crate::common::{fixture_model, protosac};
use std::path::Path;

#[path = "../../../tests/support/broken_checkpoints.rs"]
mod broken_checkpoints;
use broken_checkpoints::{broken, PROTO};

/// Writes every broken variant into `dir`, returning (path, what the refusal must say).
fn write_broken(dir: &Path) -> Vec<(String, &'static str)> {
    broken()
        .into_iter()
        .map(|(stem, bytes, says)| {
            let path = dir.join(format!("{stem}.safetensors"));
            std::fs::write(&path, bytes).unwrap();
            (path.to_string_lossy().into_owned(), says)
        })
        .collect()
}

/// Runs `protosac` with `args` (the broken file's path in them) and checks the refusal: exit 1,
/// no panic, stderr ending in one `error:` line that names the file and the problem, after at
/// most `progress` other lines.
fn refused_after(progress: usize, args: &[&str], file: &str, says: &str) {
    let out = protosac(args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "protosac {args:?} accepted a broken checkpoint:\n{stderr}");
    assert_eq!(out.status.code(), Some(1), "protosac {args:?}: {stderr}");
    assert!(!stderr.contains("panicked"), "protosac {args:?} panicked:\n{stderr}");
    let lines: Vec<&str> = stderr.trim_end().lines().collect();
    assert!(lines.len() <= progress + 1, "protosac {args:?}: one clear line expected:\n{stderr}");
    let line = lines.last().copied().unwrap_or_default();
    assert!(line.starts_with("error: ") && line.contains(file) && line.contains(says), "{args:?}: {line}");
    assert_eq!(lines.iter().filter(|l| l.starts_with("error")).count(), 1, "{args:?}: {stderr}");
}

fn refused(args: &[&str], file: &str, says: &str) {
    refused_after(0, args, file, says)
}

#[test]
fn explain_refuses_broken_checkpoints() {
    let dir = tempfile::tempdir().unwrap();
    for (file, says) in write_broken(dir.path()) {
        refused(&["explain", "--model", &file, "--state", "1,0,0"], &file, says);
    }
}

#[test]
fn eval_refuses_broken_checkpoints() {
    let dir = tempfile::tempdir().unwrap();
    for (file, says) in write_broken(dir.path()) {
        refused(&["eval", "--model", &file, "--episodes", "1", "--seed", "0"], &file, says);
    }
}

#[test]
fn report_refuses_broken_checkpoints_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let good = fixture_model(&format!("{PROTO}.safetensors"));
    let good = good.to_string_lossy();
    for (file, says) in write_broken(dir.path()) {
        let out = dir.path().join("report");
        let out_s = out.to_string_lossy();
        refused(&["report", "--model", &file, "--episodes", "1", "--out", &out_s], &file, says);
        // Beside a good model too: the whole report is refused. (The models before it are
        // still computed first, one progress line each, and then thrown away.)
        let args = ["report", "--model", &good, "--model", &file, "--episodes", "1", "--out", &out_s];
        refused_after(1, &args, &file, says);
        assert!(!out.exists(), "report wrote {} for a refused checkpoint", out.display());
    }
}

#[test]
fn report_on_a_directory_skips_broken_checkpoints_with_a_warning() {
    let models = tempfile::tempdir().unwrap();
    let broken = write_broken(models.path());
    std::fs::copy(fixture_model(&format!("{PROTO}.safetensors")), models.path().join("good.safetensors"))
        .unwrap();
    let out = tempfile::tempdir().unwrap();
    let models_s = models.path().to_string_lossy();
    let out_s = out.path().to_string_lossy();
    let run = protosac(&["report", "--models", &models_s, "--episodes", "1", "--out", &out_s]);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    for (file, says) in &broken {
        assert!(
            stderr
                .lines()
                .any(|l| l.starts_with("warning: skipped") && l.contains(file.as_str()) && l.contains(says)),
            "{file} not skipped with `{says}`:\n{stderr}"
        );
    }
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("report.json")).unwrap()).unwrap();
    let ids: Vec<&str> =
        report["models"].as_array().unwrap().iter().filter_map(|m| m["id"].as_str()).collect();
    assert_eq!(ids, ["good"], "only the good model is reported");
    assert_eq!(report["skipped"].as_array().map(Vec::len), Some(broken.len()), "{}", report["skipped"]);
}
