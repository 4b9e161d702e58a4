//! The resume sidecar `checkpoints/step_N.state.safetensors` (`--save-replay-buffer`): what an
//! exact continuation of a run needs beyond its checkpoint. The replay buffer's filled rows,
//! the trainer's ChaCha8 generator (seed, stream, word position), the episode in progress
//! (observation, return, length, the env's own snapshot with its generator and time-limit
//! count), the agent's extra state (gSDE's noise matrix, ProtoSAC's initialisation flags), the
//! loop's counters, the run's target and its best evaluation so far. Torch's generator needs
//! no state: the loop reseeds it from (seed, step) at every step (mod.rs, [`torch_seed`]).
//! Plain safetensors (the buffer is NumPy-readable); the layout: docs/checkpoint-format.md.

use crate::checkpoint::{write_atomic, Evaluation, TensorMap};
use crate::error::{CoreError, Result};
use crate::train::replay_buffer::{ObsStore, ReplayBuffer};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use tch::{Device, Kind, Tensor};

/// The sidecar's `format` metadata, and the layout version this code reads and writes.
const FORMAT: &str = "protosac-run-state";
const VERSION: u32 = 1;
/// What a checkpoint's sidecar is called: `step_N.safetensors` → `step_N.state.safetensors`.
pub const STATE_SUFFIX: &str = ".state.safetensors";

/// The sidecar beside checkpoint `checkpoint`.
pub fn sidecar_path(checkpoint: &Path) -> PathBuf {
    let name = checkpoint.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let stem = name.strip_suffix(".safetensors").unwrap_or(&name);
    checkpoint.with_file_name(format!("{stem}{STATE_SUFFIX}"))
}

/// Torch's seed at env step `step` of a run seeded `seed` (splitmix64 of both): every draw of
/// that step (actions, the update's noise, gSDE's matrix) is a function of (seed, step), so
/// a resumed run needs no state of torch's generator.
pub fn torch_seed(seed: u64, step: u64) -> i64 {
    let mix = |mut z: u64| {
        z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    };
    mix(mix(seed) ^ step) as i64
}

/// The sidecar's scalars, as JSON in its metadata (integers exact; the ChaCha word position
/// is a u128, written as a decimal string).
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Scalars {
    version: u32,
    num_timesteps: u64,
    episodes: u64,
    target_steps: u64,
    /// Wall seconds of the run up to this state (monitor.csv and evaluations.csv times go on
    /// from there).
    wall_seconds: f64,
    episode_length: u64,
    buffer_capacity: usize,
    buffer_pos: usize,
    obs_dim: usize,
    act_dim: usize,
    rng_stream: u64,
    rng_word_pos: String,
    best: Option<Evaluation>,
}

/// The loop's state at a checkpoint, borrowed for writing.
pub(super) struct StateRef<'a> {
    pub num_timesteps: u64,
    pub episodes: u64,
    pub target_steps: u64,
    pub wall_seconds: f64,
    pub rng: &'a ChaCha8Rng,
    pub buffer: &'a ReplayBuffer,
    pub obs: &'a [f32],
    pub ep_return: f64,
    pub ep_len: usize,
    /// `None` for envs without a snapshot (resume then starts a new episode).
    pub env: Option<Vec<u8>>,
    pub agent: Vec<(String, Tensor)>,
    pub best: Option<Evaluation>,
}

/// A sidecar read back.
pub(super) struct RunState {
    pub num_timesteps: u64,
    pub episodes: u64,
    pub target_steps: u64,
    pub wall_seconds: f64,
    pub rng: ChaCha8Rng,
    pub buffer: ReplayBuffer,
    pub obs: Vec<f32>,
    pub ep_return: f64,
    pub ep_len: usize,
    pub env: Option<Vec<u8>>,
    pub agent: TensorMap,
    pub best: Option<Evaluation>,
}

fn le<T: Copy, const N: usize>(v: &[T], f: impl Fn(T) -> [u8; N]) -> Vec<u8> {
    let mut out = Vec::with_capacity(v.len() * N);
    for &x in v {
        out.extend_from_slice(&f(x));
    }
    out
}

fn obs_bytes(s: &ObsStore) -> (Dtype, Vec<u8>) {
    match s {
        ObsStore::F32(v) => (Dtype::F32, le(v, f32::to_le_bytes)),
        ObsStore::U8(v) => (Dtype::U8, v.clone()),
    }
}

/// The bytes of a sidecar holding `s`.
pub(super) fn encode(path: &Path, s: &StateRef) -> Result<Vec<u8>> {
    let rows = s.buffer.rows();
    let (len, (od, act_dim)) = (s.buffer.len(), s.buffer.dims());
    let mut entries: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = Vec::new();
    let (obs_dtype, obs) = obs_bytes(rows.obs);
    let (_, next_obs) = obs_bytes(rows.next_obs);
    entries.push(("buffer.obs".into(), obs_dtype, vec![len, od], obs));
    entries.push(("buffer.next_obs".into(), obs_dtype, vec![len, od], next_obs));
    entries.push((
        "buffer.actions".into(),
        Dtype::F32,
        vec![len, act_dim],
        le(rows.actions, f32::to_le_bytes),
    ));
    entries.push(("buffer.rewards".into(), Dtype::F32, vec![len], le(rows.rewards, f32::to_le_bytes)));
    entries.push(("buffer.dones".into(), Dtype::F32, vec![len], le(rows.dones, f32::to_le_bytes)));
    entries.push(("buffer.steps".into(), Dtype::U64, vec![len], le(rows.steps, u64::to_le_bytes)));
    entries.push(("rng.seed".into(), Dtype::U8, vec![32], s.rng.get_seed().to_vec()));
    entries.push(("episode.obs".into(), Dtype::F32, vec![od], le(s.obs, f32::to_le_bytes)));
    entries.push(("episode.return".into(), Dtype::F64, vec![1], s.ep_return.to_le_bytes().to_vec()));
    if let Some(env) = &s.env {
        entries.push(("env.snapshot".into(), Dtype::U8, vec![env.len()], env.clone()));
    }
    for (name, t) in &s.agent {
        let t = t.detach().to_device(Device::Cpu).to_kind(Kind::Float).contiguous();
        let shape: Vec<usize> = t.size().iter().map(|&d| d as usize).collect();
        let values = Vec::<f32>::try_from(t.flatten(0, -1)).map_err(CoreError::Torch)?;
        entries.push((name.clone(), Dtype::F32, shape, le(&values, f32::to_le_bytes)));
    }
    let scalars = Scalars {
        version: VERSION,
        num_timesteps: s.num_timesteps,
        episodes: s.episodes,
        target_steps: s.target_steps,
        wall_seconds: s.wall_seconds,
        episode_length: s.ep_len as u64,
        buffer_capacity: s.buffer.capacity(),
        buffer_pos: rows.pos,
        obs_dim: od,
        act_dim,
        rng_stream: s.rng.get_stream(),
        rng_word_pos: s.rng.get_word_pos().to_string(),
        best: s.best.clone(),
    };
    let views = entries
        .iter()
        .map(|(name, dtype, shape, bytes)| {
            TensorView::new(*dtype, shape.clone(), bytes)
                .map(|v| (name.clone(), v))
                .map_err(|e| CoreError::checkpoint(path, format!("tensor `{name}`: {e}")))
        })
        .collect::<Result<Vec<_>>>()?;
    let json = serde_json::to_string(&scalars).map_err(|e| CoreError::Invalid(e.to_string()))?;
    let metadata = HashMap::from([("format".to_string(), FORMAT.to_string()), ("state".to_string(), json)]);
    safetensors::serialize(views, &Some(metadata))
        .map_err(|e| CoreError::checkpoint(path, format!("serialising: {e}")))
}

/// Writes the sidecar at `path` atomically, then removes the run's older sidecars (each holds
/// a whole replay buffer; only the newest is needed).
pub(super) fn write(path: &Path, s: &StateRef) -> Result<()> {
    write_atomic(path, &encode(path, s)?)?;
    if let Some(dir) = path.parent() {
        for (step, old) in sidecars(dir) {
            if step < s.num_timesteps {
                let _ = std::fs::remove_file(old);
            }
        }
    }
    Ok(())
}

/// The sidecars in a checkpoints directory, by step.
pub(super) fn sidecars(dir: &Path) -> Vec<(u64, PathBuf)> {
    let Ok(entries) = std::fs::read_dir(dir) else { return Vec::new() };
    let mut out: Vec<(u64, PathBuf)> = entries
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let step = name.strip_prefix("step_")?.strip_suffix(STATE_SUFFIX)?.parse().ok()?;
            Some((step, e.path()))
        })
        .collect();
    out.sort();
    out
}

/// Reads the sidecar at `path`.
pub(super) fn read(path: &Path) -> Result<RunState> {
    let bytes = std::fs::read(path).map_err(|e| CoreError::io(path, e))?;
    let bad = |m: String| CoreError::checkpoint(path, m);
    let (_, meta) =
        SafeTensors::read_metadata(&bytes).map_err(|e| bad(format!("not a safetensors file: {e}")))?;
    let meta = meta.metadata().clone().unwrap_or_default();
    if meta.get("format").map(String::as_str) != Some(FORMAT) {
        return Err(bad(format!("not a run-state sidecar (no `format: {FORMAT}` metadata)")));
    }
    let sc: Scalars = serde_json::from_str(meta.get("state").map(String::as_str).unwrap_or(""))
        .map_err(|e| bad(format!("its `state` metadata: {e}")))?;
    if sc.version != VERSION {
        return Err(bad(format!("run-state version {} (this build reads {VERSION})", sc.version)));
    }
    let st = SafeTensors::deserialize(&bytes).map_err(|e| bad(e.to_string()))?;
    let raw = |name: &str, dtype: Dtype| -> Result<&[u8]> {
        let t = st.tensor(name).map_err(|_| bad(format!("missing tensor `{name}`")))?;
        if t.dtype() != dtype {
            return Err(bad(format!("tensor `{name}` is {:?}, expected {dtype:?}", t.dtype())));
        }
        Ok(t.data())
    };
    let f32s = |name: &str| -> Result<Vec<f32>> {
        Ok(raw(name, Dtype::F32)?
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect())
    };
    let obs_store = |name: &str| -> Result<ObsStore> {
        let t = st.tensor(name).map_err(|_| bad(format!("missing tensor `{name}`")))?;
        match t.dtype() {
            Dtype::U8 => Ok(ObsStore::U8(t.data().to_vec())),
            _ => Ok(ObsStore::F32(f32s(name)?)),
        }
    };
    let steps: Vec<u64> = raw("buffer.steps", Dtype::U64)?
        .chunks_exact(8)
        .map(|c| u64::from_le_bytes(c.try_into().unwrap()))
        .collect();
    let buffer = ReplayBuffer::from_rows(
        sc.buffer_capacity,
        sc.obs_dim,
        sc.act_dim,
        obs_store("buffer.obs")?,
        obs_store("buffer.next_obs")?,
        f32s("buffer.actions")?,
        f32s("buffer.rewards")?,
        f32s("buffer.dones")?,
        steps,
        sc.buffer_pos,
    )
    .map_err(bad)?;
    let seed: [u8; 32] =
        raw("rng.seed", Dtype::U8)?.try_into().map_err(|_| bad("rng.seed is not 32 bytes".into()))?;
    let mut rng = ChaCha8Rng::from_seed(seed);
    rng.set_stream(sc.rng_stream);
    rng.set_word_pos(sc.rng_word_pos.parse().map_err(|_| bad("rng_word_pos is not a number".into()))?);
    let ep_return = f64::from_le_bytes(
        raw("episode.return", Dtype::F64)?
            .try_into()
            .map_err(|_| bad("episode.return is not one f64".into()))?,
    );
    let env = st.tensor("env.snapshot").ok().map(|t| t.data().to_vec());
    let mut agent = TensorMap { path: path.into(), tensors: HashMap::new() };
    for (name, view) in st.tensors() {
        if name.starts_with("agent.") {
            let shape: Vec<i64> = view.shape().iter().map(|&d| d as i64).collect();
            let values = f32s(&name)?;
            agent.tensors.insert(name, Tensor::from_slice(&values).view(shape.as_slice()));
        }
    }
    Ok(RunState {
        num_timesteps: sc.num_timesteps,
        episodes: sc.episodes,
        target_steps: sc.target_steps,
        wall_seconds: sc.wall_seconds,
        rng,
        buffer,
        obs: f32s("episode.obs")?,
        ep_return,
        ep_len: sc.episode_length as usize,
        env,
        agent,
        best: sc.best,
    })
}

/// Refuses, before training, a run whose replay buffer would be too large to save
/// (`--save-replay-buffer`): its size at capacity against `max_bytes`.
pub(super) fn check_size(
    capacity: usize,
    obs_dim: usize,
    act_dim: usize,
    pixels: bool,
    max_bytes: u64,
) -> Result<()> {
    let bytes = capacity as u64 * ReplayBuffer::row_bytes(obs_dim, act_dim, pixels);
    if bytes > max_bytes {
        let size = |b: u64| match b as f64 / (1u64 << 30) as f64 {
            gib if gib >= 1.0 => format!("{gib:.1} GiB"),
            gib => format!("{:.1} MiB", gib * 1024.0),
        };
        return Err(CoreError::Invalid(format!(
            "the replay buffer would take {} to save ({capacity} transitions of {} bytes), more than the \
             {} limit: raise --replay-save-limit-gib, shrink the buffer (--hp buffer_size=N), or train \
             without --save-replay-buffer (a resume is then not exact)",
            size(bytes),
            ReplayBuffer::row_bytes(obs_dim, act_dim, pixels),
            size(max_bytes)
        )));
    }
    Ok(())
}
