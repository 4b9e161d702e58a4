//! Training recordings: the [`Recorder`] interface the trainer reports to (on a `step`
//! timeline, never a file format) and its sinks, [`mcap_sink`] (`run.mcap`, Foxglove) and
//! [`rerun_sink`] (`run.rrd`, with the viewer layout of [`rerun_blueprint`]). [`open`] builds
//! a [`FanOut`] from a [`RecordSpec`]: a failing sink is stopped with one warning and training
//! goes on; [`Recorder::finish`] (also run on drop) writes the footers. Topics, entities,
//! flushing, cost and the layout: docs/recordings.md.

pub mod fanout;
pub mod images;
pub mod mcap_sink;
pub mod rerun_blueprint;
pub mod rerun_sink;

pub use fanout::FanOut;

pub use crate::train::PrototypeSnapshot;
use crate::train::{AgentEvent, PrototypeChange, UpdateStats};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Why a sink could not record.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("MCAP: {0}")]
    Mcap(#[from] mcap::McapError),
    #[error("Rerun: {0}")]
    Rerun(String),
    #[error("encoding a message: {0}")]
    Json(#[from] serde_json::Error),
    #[error("`{0}` is not a recording format (available: mcap, rrd, none)")]
    UnknownFormat(String),
    #[error("the sink panicked: {0}")]
    Panicked(String),
}

/// A recording format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RecordFormat {
    /// `run.mcap`, for Foxglove and Lichtblick.
    Mcap,
    /// `run.rrd`, for the Rerun viewer.
    Rrd,
}

impl RecordFormat {
    /// The extension of this format's recording, `run.EXT` in the run directory.
    pub fn extension(self) -> &'static str {
        match self {
            RecordFormat::Mcap => "mcap",
            RecordFormat::Rrd => "rrd",
        }
    }
}

/// What to record and how often.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordSpec {
    /// Formats to write (empty: record nothing).
    pub formats: Vec<RecordFormat>,
    /// Record update statistics and a prototype snapshot every this many gradient updates
    /// (0: only at the end and at prototype events).
    pub every_updates: u64,
    /// How often the sinks flush to disk (what a killed run keeps).
    pub flush_interval: Duration,
}

impl Default for RecordSpec {
    /// Both formats, every 100 updates, flushed every 10 s.
    fn default() -> Self {
        Self {
            formats: vec![RecordFormat::Mcap, RecordFormat::Rrd],
            every_updates: 100,
            flush_interval: Duration::from_secs(10),
        }
    }
}

impl RecordSpec {
    /// Records nothing.
    pub fn none() -> Self {
        Self { formats: Vec::new(), ..Self::default() }
    }

    /// Parses `mcap,rrd`, `mcap`, `rrd` or `none` (formats, comma-separated).
    pub fn parse_formats(text: &str) -> Result<Vec<RecordFormat>, RecordError> {
        let mut out = Vec::new();
        for part in text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let f = match part.to_ascii_lowercase().as_str() {
                "none" => continue,
                "mcap" => RecordFormat::Mcap,
                "rrd" | "rerun" => RecordFormat::Rrd,
                _ => return Err(RecordError::UnknownFormat(part.into())),
            };
            if !out.contains(&f) {
                out.push(f);
            }
        }
        Ok(out)
    }
}

/// What a recording is of (MCAP metadata, the Rerun recording's name).
#[derive(Clone, Debug, Serialize)]
pub struct RunInfo {
    pub env_id: String,
    pub algo: crate::checkpoint::Algo,
    pub seed: u64,
    /// Env steps of the checkpoint resumed from (0 for a fresh run).
    pub start_step: u64,
}

/// One finished training episode.
#[derive(Clone, Debug, Serialize)]
pub struct EpisodeRecord {
    #[serde(rename = "return")]
    pub ret: f64,
    pub length: usize,
}

/// Statistics of the latest gradient update.
#[derive(Clone, Debug, Default, Serialize)]
pub struct UpdateRecord {
    /// Gradient updates so far.
    pub updates: u64,
    pub critic_loss: f64,
    /// `None` while ProtoSAC's critic-only warm-up skips the actor.
    pub actor_loss: Option<f64>,
    /// α.
    pub ent_coef: f64,
    /// −mean log π over the batch.
    pub entropy: f64,
    /// ProtoSAC: L_τ, L_orth, L_ent (eq. 13–15) when τ or the actor was updated (from the
    /// first update on, unless `tau_in_warmup` is off).
    pub tau_loss: Option<f64>,
    pub orth_loss: Option<f64>,
    pub ent_loss: Option<f64>,
}

impl UpdateRecord {
    /// From the trainer's [`UpdateStats`]: the actor loss only when the actor stepped (not in
    /// ProtoSAC's warm-up, where τ alone learns and L_τ, L_orth, L_ent are still recorded).
    pub fn new(updates: u64, s: &UpdateStats) -> Self {
        Self {
            updates,
            critic_loss: s.critic_loss,
            actor_loss: s.actor_updated.then_some(s.actor_loss),
            ent_coef: s.ent_coef,
            entropy: s.entropy,
            tau_loss: s.tau_loss,
            orth_loss: s.orth_loss,
            ent_loss: s.ent_loss,
        }
    }
}

/// One deterministic evaluation, periodic or final: the row `evaluations.csv` has.
pub use crate::explain::evaluate::Evaluation;

/// A rendered image of one prototype's new source state.
#[derive(Clone, Debug)]
pub struct SourceImage {
    pub index: usize,
    /// The env step at which the source state was seen.
    pub source_step: u64,
    /// PNG bytes (the env's renderer).
    pub png: Vec<u8>,
}

impl AgentEvent {
    /// `initialised`, `replaced` or `projected`.
    pub fn kind(&self) -> &'static str {
        match self {
            AgentEvent::PrototypesInitialised { .. } => "initialised",
            AgentEvent::PrototypesReplaced { .. } => "replaced",
            AgentEvent::PrototypesProjected { .. } => "projected",
        }
    }
    /// The prototypes that took a new source state.
    pub fn changes(&self) -> &[PrototypeChange] {
        match self {
            AgentEvent::PrototypesInitialised { changes, .. }
            | AgentEvent::PrototypesReplaced { changes, .. }
            | AgentEvent::PrototypesProjected { changes, .. } => changes,
        }
    }
}

/// Where the trainer's records go. Every method gets the env step the record belongs to.
/// A sink returns its error; [`FanOut`] turns the first one into a warning and drops the sink.
pub trait Recorder {
    /// For messages: the file or target written.
    fn name(&self) -> String;
    fn episode(&mut self, step: u64, e: &EpisodeRecord) -> Result<(), RecordError>;
    fn update(&mut self, step: u64, u: &UpdateRecord) -> Result<(), RecordError>;
    fn eval(&mut self, step: u64, e: &Evaluation) -> Result<(), RecordError>;
    fn prototypes(&mut self, step: u64, p: &PrototypeSnapshot) -> Result<(), RecordError>;
    /// Prototype initialisation, replacement or projection (old and new source states).
    fn prototype_event(&mut self, step: u64, e: &AgentEvent) -> Result<(), RecordError>;
    fn source_image(&mut self, step: u64, img: &SourceImage) -> Result<(), RecordError>;
    /// Makes what was recorded so far readable from disk.
    fn flush(&mut self) -> Result<(), RecordError>;
    /// Completes the file (footers, indexes); later calls do nothing.
    fn finish(&mut self) -> Result<(), RecordError>;
}

/// Opens a sink of each format in `spec` in `dir`. A sink that cannot be opened is reported
/// with one warning and left out; the fan-out may end up empty, and training goes on.
pub fn open(spec: &RecordSpec, dir: &Path, info: &RunInfo) -> FanOut {
    let mut sinks: Vec<Box<dyn Recorder>> = Vec::new();
    for &format in &spec.formats {
        let path = free_path(dir, format);
        let sink: Result<Box<dyn Recorder>, RecordError> = match format {
            RecordFormat::Mcap => mcap_sink::McapSink::create(&path, info).map(|s| Box::new(s) as _),
            RecordFormat::Rrd => rerun_sink::RerunSink::create(&path, info).map(|s| Box::new(s) as _),
        };
        match sink {
            Ok(s) => sinks.push(s),
            Err(e) => {
                eprintln!("warning: not recording {}: {e}; training goes on without it", path.display())
            }
        }
    }
    FanOut::new(sinks, spec.flush_interval)
}

/// `run.EXT`, or `run-1.EXT`, `run-2.EXT`, … when an earlier recording is a regular file there.
fn free_path(dir: &Path, format: RecordFormat) -> PathBuf {
    let ext = format.extension();
    let is_file = |p: &Path| std::fs::metadata(p).map(|m| m.is_file()).unwrap_or(false);
    let first = dir.join(format!("run.{ext}"));
    if !is_file(&first) {
        return first;
    }
    (1..).map(|k| dir.join(format!("run-{k}.{ext}"))).find(|p| !is_file(p)).expect("a free name")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_parse() {
        use RecordFormat::*;
        assert_eq!(RecordSpec::parse_formats("mcap,rrd").unwrap(), vec![Mcap, Rrd]);
        assert_eq!(RecordSpec::parse_formats("rrd, mcap,rrd").unwrap(), vec![Rrd, Mcap]);
        assert_eq!(RecordSpec::parse_formats("none").unwrap(), vec![]);
        assert!(matches!(RecordSpec::parse_formats("csv"), Err(RecordError::UnknownFormat(f)) if f == "csv"));
    }

    #[test]
    fn an_existing_recording_is_not_overwritten() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(free_path(dir.path(), RecordFormat::Mcap), dir.path().join("run.mcap"));
        std::fs::write(dir.path().join("run.mcap"), b"x").unwrap();
        assert_eq!(free_path(dir.path(), RecordFormat::Mcap), dir.path().join("run-1.mcap"));
        std::fs::write(dir.path().join("run-1.mcap"), b"x").unwrap();
        assert_eq!(free_path(dir.path(), RecordFormat::Mcap), dir.path().join("run-2.mcap"));
        assert_eq!(free_path(dir.path(), RecordFormat::Rrd), dir.path().join("run.rrd"));
    }
}
