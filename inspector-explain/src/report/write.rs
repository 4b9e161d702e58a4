//! Writing a report: report.json (every number), report.md with its figures under `assets/`,
//! and the self-contained report.html ([`super::markdown`], [`super::html`] render them).

use super::data::Report;
use super::{html, markdown};
use crate::error::{ExplainError, Result};
use std::path::{Path, PathBuf};

/// report.json: the report with every number (figures are in the HTML).
pub fn to_json(report: &Report) -> String {
    serde_json::to_string_pretty(report).expect("a report serialises")
}

/// The files [`write()`] wrote.
#[derive(Clone, Debug)]
pub struct Written {
    pub html: PathBuf,
    pub json: PathBuf,
    pub markdown: PathBuf,
    pub assets: Vec<PathBuf>,
}

/// Writes report.json, report.md (its figures under `assets/`) and the self-contained
/// report.html into `dir`, creating it.
pub fn write(report: &Report, dir: &Path) -> Result<Written> {
    let io = |p: &Path, e: std::io::Error| ExplainError::io(p, e);
    std::fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
    let mut assets = Vec::new();
    for (rel, bytes) in markdown::assets(report) {
        let p = dir.join(&rel);
        if let Some(parent) = p.parent() {
            std::fs::create_dir_all(parent).map_err(|e| io(parent, e))?;
        }
        std::fs::write(&p, bytes).map_err(|e| io(&p, e))?;
        assets.push(p);
    }
    let put = |name: &str, text: String| -> Result<PathBuf> {
        let p = dir.join(name);
        std::fs::write(&p, text).map_err(|e| io(&p, e))?;
        Ok(p)
    };
    Ok(Written {
        json: put("report.json", to_json(report))?,
        markdown: put("report.md", markdown::render(report))?,
        html: put("report.html", html::render(report))?,
        assets,
    })
}
