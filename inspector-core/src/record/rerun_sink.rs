//! The Rerun sink (`run.rrd`, open with `rerun run.rrd`, rerun-sdk 0.36.3), on the `step`
//! timeline (entities: docs/recordings.md, "Rerun"), with the viewer layout of
//! [`super::rerun_blueprint`] in the same file. The SDK encodes on its own threads;
//! `RrdFile`, this module's file writer in place of the SDK's `FileSink`, writes on the SDK's
//! forwarding thread and reports its first error at the next flush, so a full disk cannot hang
//! training (why: docs/recordings.md, "Robustness").

use super::rerun_blueprint::{self, Layout};
use super::{
    AgentEvent, EpisodeRecord, Evaluation, PrototypeSnapshot, RecordError, Recorder, RunInfo, SourceImage,
    UpdateRecord,
};
use rerun::external::re_log_encoding::Encoder;
use rerun::external::re_log_encoding::{CrateVersion, EncodingOptions};
use rerun::log::{ChunkBatcherConfig, LogMsg};
use rerun::sink::{LogSink, SinkFlushError};
use rerun::{
    AsComponents, BarChart, EncodedImage, MediaType, RecordingStream, RecordingStreamBuilder, Scalars,
    TextDocument, TextLog, TextLogLevel,
};
use std::collections::BTreeSet;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

/// Entity paths: a contract other tools rely on (docs/recordings.md, "Rerun"); the sink logs
/// to them and the blueprint shows them.
pub mod entity {
    pub const RUN: &str = "run";
    pub const EPISODE_RETURN: &str = "train/episode/return";
    pub const EPISODE_LENGTH: &str = "train/episode/length";
    pub const CRITIC_LOSS: &str = "train/update/critic_loss";
    pub const ACTOR_LOSS: &str = "train/update/actor_loss";
    pub const ALPHA: &str = "train/update/alpha";
    pub const ENTROPY: &str = "train/update/entropy";
    pub const TAU_LOSS: &str = "train/update/tau_loss";
    pub const ORTH_LOSS: &str = "train/update/orth_loss";
    pub const ENT_LOSS: &str = "train/update/ent_loss";
    pub const EVAL_MEAN_RETURN: &str = "train/eval/mean_return";
    pub const EVAL_STD_RETURN: &str = "train/eval/std_return";
    pub const EVAL_MEAN_LENGTH: &str = "train/eval/mean_length";
    pub const PROTOTYPE_TAU: &str = "prototypes/tau";
    pub const PROTOTYPE_USAGE: &str = "prototypes/usage";
    pub const PROTOTYPE_DRIFT: &str = "prototypes/drift";
    pub const PROTOTYPE_EVENTS: &str = "prototypes/events";

    /// `prototypes/{i}/{what}`: `tau`, `mu`, `sigma`, `action`.
    pub fn prototype(i: usize, what: &str) -> String {
        format!("prototypes/{i}/{what}")
    }

    /// `prototypes/{i}/state`: the PNG of prototype `i`'s source state.
    pub fn prototype_state(i: usize) -> String {
        prototype(i, "state")
    }
}

/// How long a periodic flush may wait for the writer thread before training moves on.
const FLUSH_TIMEOUT: Duration = Duration::from_secs(10);

pub struct RerunSink {
    path: PathBuf,
    /// `None` once finished.
    rec: Option<RecordingStream>,
    /// The file writer's state, shared with the [`RrdFile`] the stream owns.
    file: Arc<Mutex<RrdState>>,
    /// The algorithm's actor has prototypes (the layout shows them).
    has_prototypes: bool,
    /// τ of the latest prototype snapshot, for the final layout's image grid.
    last_tau: Vec<f32>,
    /// Prototypes whose source image was recorded.
    with_image: BTreeSet<usize>,
}

/// The encoder writing `run.rrd`, and the first error it met (after which it is dropped).
struct RrdState {
    encoder: Option<Encoder<BufWriter<File>>>,
    error: Option<String>,
}

impl RrdState {
    fn fail(&mut self, e: impl std::fmt::Display) {
        self.error.get_or_insert_with(|| e.to_string());
        // Finishing what is left may fail again; the first error is the one reported.
        self.encoder = None;
    }

    /// Writes the footer and flushes; later calls do nothing.
    fn finish(&mut self) {
        if let Some(mut encoder) = self.encoder.take() {
            let done = encoder.finish().map_err(|e| e.to_string()).and_then(|()| {
                let mut w = encoder.into_inner().map_err(|e| e.to_string())?;
                w.flush().map_err(|e| e.to_string())
            });
            if let Err(e) = done {
                self.fail(e);
            }
        }
    }

    fn result(&self) -> Result<(), RecordError> {
        self.error.as_ref().map_or(Ok(()), |e| Err(RecordError::Rerun(e.clone())))
    }
}

fn lock(state: &Mutex<RrdState>) -> MutexGuard<'_, RrdState> {
    state.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// The recording stream's sink: appends each message to the .rrd encoder, synchronously.
struct RrdFile {
    state: Arc<Mutex<RrdState>>,
}

impl LogSink for RrdFile {
    fn send(&self, msg: LogMsg) {
        let mut s = lock(&self.state);
        if let Some(encoder) = s.encoder.as_mut() {
            if let Err(e) = encoder.append(&msg) {
                s.fail(e);
            }
        }
    }

    fn flush_blocking(&self, _timeout: Duration) -> Result<(), SinkFlushError> {
        let mut s = lock(&self.state);
        if let Some(encoder) = s.encoder.as_mut() {
            if let Err(e) = encoder.flush_blocking() {
                s.fail(e);
            }
        }
        s.error.as_ref().map_or(Ok(()), |e| Err(SinkFlushError::failed(e.clone())))
    }

    fn defers_finalization_to_shutdown(&self) -> bool {
        true
    }
}

impl Drop for RrdFile {
    /// The stream drops its sink when it closes: the footer goes out then.
    fn drop(&mut self) {
        lock(&self.state).finish();
    }
}

fn rerun_err(e: impl std::fmt::Display) -> RecordError {
    RecordError::Rerun(e.to_string())
}

impl RerunSink {
    /// Creates `path` and starts a recording named after the run.
    pub fn create(path: &Path, info: &RunInfo) -> Result<Self, RecordError> {
        // Chunks are cut at our own flushes (every `RecordSpec::flush_interval`) rather than
        // every 200 ms: each entity then gets one chunk per flush, which keeps the file and
        // the footer's manifest small.
        let batching = ChunkBatcherConfig { flush_tick: Duration::MAX, ..ChunkBatcherConfig::DEFAULT };
        let file = File::create(path).map_err(|source| RecordError::Io { path: path.into(), source })?;
        let encoder = Encoder::new_eager(
            CrateVersion::LOCAL,
            EncodingOptions::PROTOBUF_COMPRESSED,
            BufWriter::with_capacity(1 << 16, file),
        )
        .map_err(rerun_err)?;
        let state = Arc::new(Mutex::new(RrdState { encoder: Some(encoder), error: None }));
        let sink: Box<dyn LogSink> = Box::new(RrdFile { state: state.clone() });
        let rec = RecordingStreamBuilder::new("protosac")
            .recording_name(format!("{}-{}-seed{}", info.env_id, info.algo, info.seed))
            .batcher_config(batching)
            // `--record` decides, not the RERUN environment variable.
            .enabled(true)
            .set_sinks(vec![sink])
            .map_err(rerun_err)?;
        let about = format!(
            "# protosac training run\n\n- env: `{}`\n- algo: `{}`\n- seed: {}\n- start step: {}\n- created by: protosac {}\n",
            info.env_id,
            info.algo,
            info.seed,
            info.start_step,
            env!("CARGO_PKG_VERSION")
        );
        rec.log_static(entity::RUN, &TextDocument::new(about).with_media_type(MediaType::markdown()))
            .map_err(rerun_err)?;
        // The layout goes first, so a killed run's file opens with it too; it has no image
        // grid yet (which prototypes rank highest is known at the end, see `finish`).
        let has_prototypes = info.algo.has_prototypes();
        rerun_blueprint::send(&rec, &Layout { prototypes: has_prototypes, images: Vec::new() })?;
        let mut sink = Self {
            path: path.into(),
            rec: Some(rec),
            file: state,
            has_prototypes,
            last_tau: Vec::new(),
            with_image: BTreeSet::new(),
        };
        // The header is on disk at once, and a write error shows here.
        sink.flush()?;
        Ok(sink)
    }

    /// The stream with its `step` time set, or `None` once finished.
    fn at(&self, step: u64) -> Option<&RecordingStream> {
        let rec = self.rec.as_ref()?;
        rec.set_time_sequence("step", step as i64);
        Some(rec)
    }
}

fn log(
    rec: &RecordingStream,
    path: impl Into<rerun::EntityPath>,
    what: &impl AsComponents,
) -> Result<(), RecordError> {
    rec.log(path, what).map_err(rerun_err)
}

fn scalars(values: &[f32]) -> Scalars {
    Scalars::new(values.iter().map(|&v| v as f64))
}

impl Recorder for RerunSink {
    fn name(&self) -> String {
        self.path.display().to_string()
    }

    fn episode(&mut self, step: u64, e: &EpisodeRecord) -> Result<(), RecordError> {
        let Some(rec) = self.at(step) else { return Ok(()) };
        log(rec, entity::EPISODE_RETURN, &Scalars::single(e.ret))?;
        log(rec, entity::EPISODE_LENGTH, &Scalars::single(e.length as f64))
    }

    fn update(&mut self, step: u64, u: &UpdateRecord) -> Result<(), RecordError> {
        let Some(rec) = self.at(step) else { return Ok(()) };
        let values = [
            (entity::CRITIC_LOSS, Some(u.critic_loss)),
            (entity::ACTOR_LOSS, u.actor_loss),
            (entity::ALPHA, Some(u.ent_coef)),
            (entity::ENTROPY, Some(u.entropy)),
            (entity::TAU_LOSS, u.tau_loss),
            (entity::ORTH_LOSS, u.orth_loss),
            (entity::ENT_LOSS, u.ent_loss),
        ];
        for (path, v) in values {
            if let Some(v) = v {
                log(rec, path, &Scalars::single(v))?;
            }
        }
        Ok(())
    }

    fn eval(&mut self, step: u64, e: &Evaluation) -> Result<(), RecordError> {
        let Some(rec) = self.at(step) else { return Ok(()) };
        log(rec, entity::EVAL_MEAN_RETURN, &Scalars::single(e.mean))?;
        log(rec, entity::EVAL_STD_RETURN, &Scalars::single(e.std))?;
        let mean_length = e.lengths.iter().sum::<usize>() as f64 / e.lengths.len().max(1) as f64;
        log(rec, entity::EVAL_MEAN_LENGTH, &Scalars::single(mean_length))
    }

    fn prototypes(&mut self, step: u64, p: &PrototypeSnapshot) -> Result<(), RecordError> {
        let Some(rec) = self.at(step) else { return Ok(()) };
        log(rec, entity::PROTOTYPE_TAU, &BarChart::new(p.tau.clone()))?;
        if !p.usage.is_empty() {
            log(rec, entity::PROTOTYPE_USAGE, &BarChart::new(p.usage.clone()))?;
        }
        if let Some(drift) = &p.drift {
            log(rec, entity::PROTOTYPE_DRIFT, &BarChart::new(drift.clone()))?;
        }
        for (i, tau) in p.tau.iter().enumerate() {
            log(rec, entity::prototype(i, "tau"), &Scalars::single(*tau as f64))?;
            if let Some(mu) = p.mu.get(i) {
                log(rec, entity::prototype(i, "mu"), &scalars(mu))?;
            }
            if let Some(sigma) = p.sigma.get(i) {
                log(rec, entity::prototype(i, "sigma"), &scalars(sigma))?;
            }
            if let Some(action) = p.mean_action.get(i) {
                log(rec, entity::prototype(i, "action"), &scalars(action))?;
            }
        }
        self.last_tau.clone_from(&p.tau);
        Ok(())
    }

    fn prototype_event(&mut self, step: u64, e: &AgentEvent) -> Result<(), RecordError> {
        let Some(rec) = self.at(step) else { return Ok(()) };
        let mut text = format!("step {step}: {} prototype(s) {}", e.changes().len(), e.kind());
        if let AgentEvent::PrototypesReplaced { tau_threshold, .. } = e {
            text.push_str(&format!(" (τ below {tau_threshold:.4})"));
        }
        for c in e.changes() {
            let old = match (&c.old_source_state, c.old_source_step) {
                (Some(s), Some(k)) => format!("{s:?} (step {k})"),
                _ => "none".into(),
            };
            text.push_str(&format!(
                "\n  {}: {old} -> {:?} (step {})",
                c.index, c.new_source_state, c.new_source_step
            ));
        }
        log(rec, entity::PROTOTYPE_EVENTS, &TextLog::new(text).with_level(TextLogLevel::INFO))
    }

    fn source_image(&mut self, step: u64, img: &SourceImage) -> Result<(), RecordError> {
        let Some(rec) = self.at(step) else { return Ok(()) };
        let image = EncodedImage::new(img.png.clone()).with_media_type(MediaType::png());
        log(rec, entity::prototype_state(img.index), &image)?;
        self.with_image.insert(img.index);
        Ok(())
    }

    fn flush(&mut self) -> Result<(), RecordError> {
        let Some(rec) = self.rec.as_ref() else { return Ok(()) };
        match rec.flush_with_timeout(FLUSH_TIMEOUT) {
            // A slow disk: the data follows, training does not wait longer.
            Ok(()) | Err(SinkFlushError::Timeout) => lock(&self.file).result(),
            Err(e) => Err(rerun_err(e)),
        }
    }

    fn finish(&mut self) -> Result<(), RecordError> {
        let Some(rec) = self.rec.take() else { return Ok(()) };
        // The final layout, with the grid of the highest-τ prototypes of the last snapshot
        // (the final checkpoint's); a failure here still lets the footer be written.
        let images = rerun_blueprint::top_by_tau(&self.last_tau, &self.with_image);
        let layout_sent = if self.has_prototypes && !images.is_empty() {
            rerun_blueprint::send(&rec, &Layout { prototypes: true, images })
        } else {
            Ok(())
        };
        let flushed = rec.flush_with_timeout(FLUSH_TIMEOUT);
        // Dropping the last handle closes the stream and drops its sink, which writes the
        // footer (`RrdFile::drop`); finishing here too covers a stream that outlives us.
        drop(rec);
        let mut state = lock(&self.file);
        state.finish();
        state.result()?;
        layout_sent?;
        match flushed {
            Ok(()) | Err(SinkFlushError::Timeout) => Ok(()),
            Err(e) => Err(rerun_err(e)),
        }
    }
}

impl Drop for RerunSink {
    fn drop(&mut self) {
        let _ = self.finish();
    }
}
