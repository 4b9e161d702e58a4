//! The MCAP sink (`run.mcap`): JSON messages with jsonschema schemas, so Foxglove and
//! Lichtblick open the file and plot every field; source-state images as
//! `foxglove.CompressedImage` PNGs. Topics are listed in [`super`].
//!
//! Chunks are built in memory and written whole (zstd, single-threaded), and [`Recorder::flush`]
//! closes the current chunk: a killed run leaves a file whose complete chunks a non-seeking
//! reader reads. [`Recorder::finish`] writes the summary section and footer.

use super::{
    AgentEvent, EpisodeRecord, Evaluation, PrototypeSnapshot, RecordError, Recorder, RunInfo, SourceImage,
    UpdateRecord,
};
use base64::Engine;
use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions, Writer};
use serde::Serialize;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

const EPISODE_SCHEMA: &str = r#"{"title":"protosac.Episode","description":"One finished training episode","type":"object","properties":{"step":{"type":"integer","description":"env steps so far"},"return":{"type":"number"},"length":{"type":"integer"}}}"#;

const UPDATE_SCHEMA: &str = r#"{"title":"protosac.Update","description":"Statistics of the latest gradient update","type":"object","properties":{"step":{"type":"integer"},"updates":{"type":"integer"},"critic_loss":{"type":"number"},"actor_loss":{"type":["number","null"]},"ent_coef":{"type":"number","description":"alpha"},"entropy":{"type":"number"},"tau_loss":{"type":["number","null"],"description":"L_tau (eq. 13)"},"orth_loss":{"type":["number","null"],"description":"L_orth (eq. 14)"},"ent_loss":{"type":["number","null"],"description":"L_ent (eq. 15)"}}}"#;

const EVAL_SCHEMA: &str = r#"{"title":"protosac.Eval","description":"Deterministic evaluation (periodic or final)","type":"object","properties":{"step":{"type":"integer"},"mean":{"type":"number"},"std":{"type":"number"},"episodes":{"type":"integer"},"seed":{"type":"integer","description":"episode k was reset with seed + k"},"returns":{"type":"array","items":{"type":"number"}},"lengths":{"type":"array","items":{"type":"integer"}}}}"#;

const PROTOTYPES_SCHEMA: &str = r#"{"title":"protosac.Prototypes","description":"Every prototype's interpretable values","type":"object","properties":{"step":{"type":"integer"},"updates":{"type":"integer"},"tau":{"type":"array","items":{"type":"number"}},"mu":{"type":"array","items":{"type":"array","items":{"type":"number"}},"description":"before tanh"},"sigma":{"type":"array","items":{"type":"array","items":{"type":"number"}},"description":"before tanh"},"mean_action":{"type":"array","items":{"type":"array","items":{"type":"number"}},"description":"tanh(mu) in env units"},"usage":{"type":"array","items":{"type":"number"},"description":"mean P_i over recent states"},"usage_states":{"type":"integer"},"source_states":{"type":"array","items":{"type":["array","null"],"items":{"type":"number"}}},"source_steps":{"type":"array","items":{"type":["integer","null"]}},"drift":{"type":["array","null"],"items":{"type":"number"}}}}"#;

const PROTOTYPE_SCHEMA: &str = r#"{"title":"protosac.Prototype","description":"One prototype, as scalars that plot as series","type":"object","properties":{"step":{"type":"integer"},"updates":{"type":"integer"},"index":{"type":"integer"},"tau":{"type":"number"},"usage":{"type":["number","null"]},"drift":{"type":["number","null"]},"source_step":{"type":["integer","null"]},"mu":{"type":"array","items":{"type":"number"}},"sigma":{"type":"array","items":{"type":"number"}},"mean_action":{"type":"array","items":{"type":"number"}}}}"#;

const EVENT_SCHEMA: &str = r#"{"title":"protosac.PrototypeEvent","description":"Prototypes that took new source states","type":"object","properties":{"step":{"type":"integer"},"kind":{"type":"string","description":"initialised, replaced or projected"},"event":{"type":"string"},"indices":{"type":"array","items":{"type":"integer"}},"reason":{"type":"string"},"episodes":{"type":"integer"},"tau_threshold":{"type":"number"},"changes":{"type":"array","items":{"type":"object","properties":{"index":{"type":"integer"},"old_source_state":{"type":["array","null"],"items":{"type":"number"}},"old_source_step":{"type":["integer","null"]},"new_source_state":{"type":"array","items":{"type":"number"}},"new_source_step":{"type":"integer"}}}}}}"#;

/// Foxglove's own `foxglove.CompressedImage` JSON schema.
const COMPRESSED_IMAGE_SCHEMA: &str = r#"{"title":"foxglove.CompressedImage","description":"A compressed image","type":"object","properties":{"timestamp":{"type":"object","title":"time","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}},"description":"Timestamp of image"},"frame_id":{"type":"string","description":"Frame of reference for the image."},"data":{"type":"string","contentEncoding":"base64","description":"Compressed image data"},"format":{"type":"string","description":"Image format"}}}"#;

struct Channels {
    episode: u16,
    update: u16,
    eval: u16,
    prototypes: u16,
    replaced: u16,
    prototype_schema: u16,
    image_schema: u16,
    /// `/prototypes/{i}` and `/prototypes/{i}/source_image`, added on first use.
    prototype: Vec<Option<u16>>,
    image: Vec<Option<u16>>,
}

pub struct McapSink {
    path: PathBuf,
    /// `None` once finished.
    writer: Option<Writer<BufWriter<File>>>,
    ch: Channels,
    sequence: u32,
    /// Reused for every message's JSON.
    buf: Vec<u8>,
}

#[derive(Serialize)]
struct Stamped<'a, T> {
    step: u64,
    #[serde(flatten)]
    inner: &'a T,
}

#[derive(Serialize)]
struct OnePrototype<'a> {
    step: u64,
    updates: u64,
    index: usize,
    tau: f32,
    usage: Option<f32>,
    drift: Option<f32>,
    source_step: Option<u64>,
    mu: &'a [f32],
    sigma: &'a [f32],
    mean_action: &'a [f32],
}

#[derive(Serialize)]
struct EventMessage<'a> {
    kind: &'static str,
    indices: Vec<usize>,
    #[serde(flatten)]
    event: &'a AgentEvent,
}

#[derive(Serialize)]
struct Time {
    sec: u64,
    nsec: u32,
}

#[derive(Serialize)]
struct CompressedImage<'a> {
    timestamp: Time,
    frame_id: &'a str,
    data: String,
    format: &'static str,
}

fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0)
}

impl McapSink {
    /// Creates `path` and writes the header, schemas, channels and the run's metadata.
    pub fn create(path: &Path, info: &RunInfo) -> Result<Self, RecordError> {
        let file = File::create(path).map_err(|source| RecordError::Io { path: path.into(), source })?;
        let options = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            .compression_threads(0)
            .disable_seeking(true)
            .profile("")
            .library(format!("protosac {}", env!("CARGO_PKG_VERSION")));
        let mut w = options.create(BufWriter::with_capacity(1 << 16, file))?;
        let empty = BTreeMap::new();
        let channel =
            |w: &mut Writer<_>, topic: &str, name: &str, schema: &str| -> Result<u16, RecordError> {
                let id = w.add_schema(name, "jsonschema", schema.as_bytes())?;
                Ok(w.add_channel(id, topic, "json", &empty)?)
            };
        let ch = Channels {
            episode: channel(&mut w, "/train/episode", "protosac.Episode", EPISODE_SCHEMA)?,
            update: channel(&mut w, "/train/update", "protosac.Update", UPDATE_SCHEMA)?,
            eval: channel(&mut w, "/eval", "protosac.Eval", EVAL_SCHEMA)?,
            prototypes: channel(&mut w, "/prototypes", "protosac.Prototypes", PROTOTYPES_SCHEMA)?,
            replaced: channel(&mut w, "/prototypes/replaced", "protosac.PrototypeEvent", EVENT_SCHEMA)?,
            prototype_schema: w.add_schema(
                "protosac.Prototype",
                "jsonschema",
                PROTOTYPE_SCHEMA.as_bytes(),
            )?,
            image_schema: w.add_schema(
                "foxglove.CompressedImage",
                "jsonschema",
                COMPRESSED_IMAGE_SCHEMA.as_bytes(),
            )?,
            prototype: Vec::new(),
            image: Vec::new(),
        };
        let metadata = BTreeMap::from([
            ("env_id".to_string(), info.env_id.clone()),
            ("algo".to_string(), info.algo.to_string()),
            ("seed".to_string(), info.seed.to_string()),
            ("start_step".to_string(), info.start_step.to_string()),
            ("created_by".to_string(), format!("protosac {}", env!("CARGO_PKG_VERSION"))),
        ]);
        w.write_metadata(&Metadata { name: "protosac_run".into(), metadata })?;
        // Make the header, schemas and channels readable at once.
        w.flush()?;
        Ok(Self { path: path.into(), writer: Some(w), ch, sequence: 0, buf: Vec::with_capacity(4096) })
    }

    /// Writes `msg` as JSON on `channel`, stamped with the wall clock.
    fn write<T: Serialize>(&mut self, channel: u16, msg: &T) -> Result<(), RecordError> {
        let Some(w) = self.writer.as_mut() else { return Ok(()) };
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, msg)?;
        let t = now_ns();
        self.sequence = self.sequence.wrapping_add(1);
        let header =
            MessageHeader { channel_id: channel, sequence: self.sequence, log_time: t, publish_time: t };
        w.write_to_known_channel(&header, &self.buf)?;
        Ok(())
    }

    /// The channel of prototype `i`'s `/prototypes/{i}` (or its source image) topic.
    fn prototype_channel(&mut self, i: usize, image: bool) -> Result<u16, RecordError> {
        let Some(w) = self.writer.as_mut() else { return Ok(0) };
        let (slots, schema, topic, encoding) = if image {
            (&mut self.ch.image, self.ch.image_schema, format!("/prototypes/{i}/source_image"), "json")
        } else {
            (&mut self.ch.prototype, self.ch.prototype_schema, format!("/prototypes/{i}"), "json")
        };
        if slots.len() <= i {
            slots.resize(i + 1, None);
        }
        if let Some(id) = slots[i] {
            return Ok(id);
        }
        let id = w.add_channel(schema, &topic, encoding, &BTreeMap::new())?;
        slots[i] = Some(id);
        Ok(id)
    }
}

impl Recorder for McapSink {
    fn name(&self) -> String {
        self.path.display().to_string()
    }

    fn episode(&mut self, step: u64, e: &EpisodeRecord) -> Result<(), RecordError> {
        self.write(self.ch.episode, &Stamped { step, inner: e })
    }

    fn update(&mut self, step: u64, u: &UpdateRecord) -> Result<(), RecordError> {
        self.write(self.ch.update, &Stamped { step, inner: u })
    }

    fn eval(&mut self, _step: u64, e: &Evaluation) -> Result<(), RecordError> {
        // The evaluation carries its own step.
        self.write(self.ch.eval, e)
    }

    fn prototypes(&mut self, step: u64, p: &PrototypeSnapshot) -> Result<(), RecordError> {
        self.write(self.ch.prototypes, &Stamped { step, inner: p })?;
        for i in 0..p.tau.len() {
            let channel = self.prototype_channel(i, false)?;
            let msg = OnePrototype {
                step,
                updates: p.updates,
                index: i,
                tau: p.tau[i],
                usage: p.usage.get(i).copied(),
                drift: p.drift.as_ref().and_then(|d| d.get(i).copied()),
                source_step: p.source_steps.get(i).copied().flatten(),
                mu: p.mu.get(i).map_or(&[], |v| v),
                sigma: p.sigma.get(i).map_or(&[], |v| v),
                mean_action: p.mean_action.get(i).map_or(&[], |v| v),
            };
            self.write(channel, &msg)?;
        }
        Ok(())
    }

    fn prototype_event(&mut self, _step: u64, e: &AgentEvent) -> Result<(), RecordError> {
        let msg =
            EventMessage { kind: e.kind(), indices: e.changes().iter().map(|c| c.index).collect(), event: e };
        self.write(self.ch.replaced, &msg)
    }

    fn source_image(&mut self, _step: u64, img: &SourceImage) -> Result<(), RecordError> {
        let channel = self.prototype_channel(img.index, true)?;
        let t = now_ns();
        let frame_id = format!("prototype_{}", img.index);
        let msg = CompressedImage {
            timestamp: Time { sec: t / 1_000_000_000, nsec: (t % 1_000_000_000) as u32 },
            frame_id: &frame_id,
            data: base64::engine::general_purpose::STANDARD.encode(&img.png),
            format: "png",
        };
        self.write(channel, &msg)
    }

    fn flush(&mut self) -> Result<(), RecordError> {
        if let Some(w) = self.writer.as_mut() {
            w.flush()?;
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<(), RecordError> {
        let Some(mut w) = self.writer.take() else { return Ok(()) };
        w.finish()?;
        w.into_inner()
            .into_inner()
            .map_err(|e| RecordError::Io { path: self.path.clone(), source: e.into_error() })?;
        Ok(())
    }
}

impl Drop for McapSink {
    fn drop(&mut self) {
        let _ = self.finish();
    }
}
