//! The models the server serves: every `*.safetensors` under the models directory, loaded
//! without libtorch, and kept in step with the directory by a watcher that polls it. A new or
//! changed file is loaded in the background and swapped in whole; a file that fails to load
//! keeps its previous version serving (the failure is reported on `/api/models` and `/readyz`);
//! a deleted file is dropped. Readers take a snapshot (`Arc`) and never wait for a load.
//! The same scan finds the sweep directories (`sweep.json`) and reads their cells' status and
//! latest evaluation (`sweeps.rs`), so the sweep listing is as fresh as the model list.

use crate::sweeps::{self, Membership, SweepCache, SweepView};
use inspector_explain::breakdown_json::JsonExplainer;
use inspector_explain::model_id::model_id;
use inspector_explain::sweep::SWEEP_FILE;
use inspector_explain::Model;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::{Arc, RwLock};
use std::time::SystemTime;

/// One loaded model and which version of its file it is.
pub struct Loaded {
    pub id: String,
    /// The file, relative to the models directory.
    pub file: String,
    pub model: Arc<Model>,
    /// The model's pre-rendered explanation JSON pieces (the `/explain` hot path).
    pub json: JsonExplainer,
    /// Increases by one each time the file is reloaded; caches are keyed by it.
    pub version: u64,
    pub loaded_at: SystemTime,
    /// What the file looked like when it was read (size, mtime).
    stamp: (u64, SystemTime),
}

/// A file that failed to (re)load.
#[derive(Clone, Debug, serde::Serialize)]
pub struct LoadFailure {
    pub id: String,
    pub file: String,
    pub error: String,
    /// Whether an older version of it is still being served.
    pub serving_previous: bool,
}

#[derive(Default)]
struct Snapshot {
    models: BTreeMap<String, Arc<Loaded>>,
    failures: BTreeMap<String, (LoadFailure, (u64, SystemTime))>,
    sweeps: Vec<Arc<SweepView>>,
    /// Model id → its sweep and cell.
    membership: BTreeMap<String, Membership>,
    sweep_cache: SweepCache,
}

/// The registry shared by the handlers and the watcher.
pub struct Registry {
    pub dir: PathBuf,
    /// Larger checkpoint files are refused ([`DEFAULT_MAX_CHECKPOINT_BYTES`]).
    pub max_checkpoint_bytes: u64,
    inner: RwLock<Arc<Snapshot>>,
    scans: std::sync::atomic::AtomicU64,
}

/// Whether `id` could be a model id at all (ids come from file names; ASCII letters, digits and
/// `:_-.@+`, no `..`). Files with other characters in their path are skipped by [`scan`].
pub fn plausible_id(id: &str) -> bool {
    !id.is_empty()
        && id.len() <= 256
        && !id.contains("..")
        && id.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, ':' | '_' | '-' | '.' | '@' | '+'))
}

fn stamp(meta: &std::fs::Metadata) -> (u64, SystemTime) {
    (meta.len(), meta.modified().unwrap_or(SystemTime::UNIX_EPOCH))
}

/// The suffix of a training checkpoint's resume sidecar (replay buffer, RNG states): not a
/// model, and possibly large, so never loaded.
const RESUME_SIDECAR_SUFFIX: &str = ".state.safetensors";

/// The default of `--max-checkpoint-mib`: a checkpoint file larger than this is refused, not
/// read (the server reads a whole file to take a few kilobytes of tensors from it).
pub const DEFAULT_MAX_CHECKPOINT_BYTES: u64 = 512 << 20;

/// A checkpoint file the scan found: where, what it looked like, and whether it is a regular
/// file (after following a symlink) — only those are ever opened.
struct Found {
    path: PathBuf,
    stamp: crate::sweeps::Stamp,
    regular: bool,
}

/// Every checkpoint file under `dir` (temp files of atomic writes, which start with `.`, and
/// resume sidecars skipped), and every directory holding a `sweep.json` (relative to `dir`).
/// A symlinked checkpoint is stamped by its target, so a changed target reloads; symlinked
/// directories are not followed (no loops).
fn scan(dir: &Path) -> (Vec<Found>, Vec<PathBuf>) {
    let mut out = Vec::new();
    let mut sweep_dirs = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else { continue };
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with('.') {
                continue;
            }
            let Ok(file_type) = e.file_type() else { continue };
            let path = e.path();
            if file_type.is_dir() {
                stack.push(path);
            } else if name.ends_with(".safetensors") && !name.ends_with(RESUME_SIDECAR_SUFFIX) {
                // Follows a symlink (a dangling one is skipped, as a deleted file).
                let Ok(meta) = std::fs::metadata(&path) else { continue };
                out.push(Found { path, stamp: stamp(&meta), regular: meta.is_file() });
            } else if name == SWEEP_FILE {
                sweep_dirs.push(d.strip_prefix(dir).unwrap_or(&d).to_path_buf());
            }
        }
    }
    out.sort_by(|a, b| a.path.cmp(&b.path));
    sweep_dirs.sort();
    (out, sweep_dirs)
}

/// Reads a file of the models directory without ever blocking on it: opened non-blocking (a FIFO
/// swapped in after the scan cannot stall the watcher or shutdown), refused unless it is a
/// regular file of at most `max_bytes`, and read no further than that (a file that grows while
/// read). `limit` names the limit in the refusal (checkpoints here, sweep.json in `sweeps.rs`).
pub(crate) fn read_regular_file(path: &Path, max_bytes: u64, limit: &str) -> Result<Vec<u8>, String> {
    use std::io::Read;
    let mut options = std::fs::OpenOptions::new();
    options.read(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.custom_flags(libc::O_NONBLOCK);
    }
    let f = options.open(path).map_err(|e| e.to_string())?;
    let meta = f.metadata().map_err(|e| e.to_string())?;
    if !meta.is_file() {
        return Err(NOT_REGULAR.into());
    }
    if meta.len() > max_bytes {
        return Err(too_large(meta.len(), max_bytes, limit));
    }
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    f.take(max_bytes + 1).read_to_end(&mut bytes).map_err(|e| e.to_string())?;
    if bytes.len() as u64 > max_bytes {
        return Err(too_large(bytes.len() as u64, max_bytes, limit));
    }
    Ok(bytes)
}

const NOT_REGULAR: &str =
    "not a regular file (a FIFO, a device or a socket, or a symlink to one): never read";

/// How a checkpoint's limit is named in a refusal.
const CHECKPOINT_LIMIT: &str = "for a checkpoint (--max-checkpoint-mib)";

fn too_large(len: u64, max: u64, limit: &str) -> String {
    const MIB: f64 = (1u64 << 20) as f64;
    format!("{:.1} MiB, over the limit of {:.0} MiB {limit}", len as f64 / MIB, max as f64 / MIB)
}

impl Registry {
    pub fn new(dir: PathBuf) -> Self {
        Self::with_limit(dir, DEFAULT_MAX_CHECKPOINT_BYTES)
    }

    /// A registry that refuses checkpoint files over `max_checkpoint_bytes`.
    pub fn with_limit(dir: PathBuf, max_checkpoint_bytes: u64) -> Self {
        Self {
            dir,
            max_checkpoint_bytes,
            inner: RwLock::new(Arc::new(Snapshot::default())),
            scans: Default::default(),
        }
    }

    fn snapshot(&self) -> Arc<Snapshot> {
        self.inner.read().expect("registry lock").clone()
    }

    pub fn get(&self, id: &str) -> Option<Arc<Loaded>> {
        self.snapshot().models.get(id).cloned()
    }

    pub fn list(&self) -> Vec<Arc<Loaded>> {
        self.snapshot().models.values().cloned().collect()
    }

    pub fn failures(&self) -> Vec<LoadFailure> {
        self.snapshot().failures.values().map(|(f, _)| f.clone()).collect()
    }

    /// The sweeps under the directory, as the last scan read them.
    pub fn sweeps(&self) -> Vec<Arc<SweepView>> {
        self.snapshot().sweeps.clone()
    }

    /// The sweep and cell a model belongs to, if any.
    pub fn membership(&self, id: &str) -> Option<Membership> {
        self.snapshot().membership.get(id).cloned()
    }

    /// Every model with its sweep and cell, from one snapshot.
    pub fn list_with_membership(&self) -> Vec<(Arc<Loaded>, Option<Membership>)> {
        let s = self.snapshot();
        s.models.values().map(|l| (l.clone(), s.membership.get(&l.id).cloned())).collect()
    }

    /// How many scans have completed (readiness: at least one).
    pub fn scans(&self) -> u64 {
        self.scans.load(std::sync::atomic::Ordering::Acquire)
    }

    /// Brings the registry in step with the directory once; returns the ids (re)loaded.
    /// Blocking (reads files): call from a blocking thread.
    pub fn refresh(&self) -> Vec<String> {
        let old = self.snapshot();
        let mut models = BTreeMap::new();
        let mut failures = BTreeMap::new();
        let mut changed = Vec::new();
        let mut seen: HashMap<String, String> = HashMap::new();
        let (files, sweep_dirs) = scan(&self.dir);
        for Found { path, stamp: st, regular } in files {
            let rel = path.strip_prefix(&self.dir).unwrap_or(&path).to_path_buf();
            // Its path under the directory without `.safetensors`, joined by `:` (e.g.
            // `demo:checkpoints:step_30000`): one URL path segment that never names a file.
            let id = model_id(&path, Some(&self.dir));
            if !plausible_id(&id) {
                let file = rel.to_string_lossy().into_owned();
                let error =
                    "its path has characters a model id cannot hold (ASCII letters, digits and :_-.@+ only)"
                        .to_string();
                failures.insert(id.clone(), (LoadFailure { id, file, error, serving_previous: false }, st));
                continue;
            }
            let file = rel.to_string_lossy().into_owned();
            if let Some(first) = seen.get(&id) {
                // `a/b.safetensors` and `a:b.safetensors` are both `a:b`: the first (by path) is
                // served, the other is reported rather than dropped without a word.
                let error = format!(
                    "maps to the model id `{id}`, which `{first}` already has (ids join path \
                     components with `:`); rename one of them"
                );
                failures.insert(file.clone(), (LoadFailure { id, file, error, serving_previous: false }, st));
                continue;
            }
            seen.insert(id.clone(), file.clone());
            let previous = old.models.get(&id);
            if let Some(p) = previous.filter(|p| p.stamp == st) {
                models.insert(id, p.clone());
                continue;
            }
            // A file that already failed in this exact state is not retried until it changes.
            if let Some((f, fst)) = old.failures.get(&id).filter(|(_, fst)| *fst == st) {
                if let Some(p) = previous {
                    models.insert(id.clone(), p.clone());
                }
                failures.insert(id, (f.clone(), *fst));
                continue;
            }
            let loaded = if regular {
                read_regular_file(&path, self.max_checkpoint_bytes, CHECKPOINT_LIMIT)
                    .map_err(|m| format!("{file}: {m}"))
                    .and_then(|bytes| Model::from_bytes(&path, &bytes).map_err(|e| relative_error(&e, &file)))
            } else {
                Err(format!("{file}: {NOT_REGULAR}"))
            };
            match loaded {
                Ok(model) => {
                    let version = previous.map(|p| p.version + 1).unwrap_or(1);
                    let loaded = Loaded {
                        id: id.clone(),
                        file,
                        json: JsonExplainer::new(&model, &id),
                        model: Arc::new(model),
                        version,
                        loaded_at: SystemTime::now(),
                        stamp: st,
                    };
                    models.insert(id.clone(), Arc::new(loaded));
                    changed.push(id);
                }
                Err(error) => {
                    let failure =
                        LoadFailure { id: id.clone(), error, file, serving_previous: previous.is_some() };
                    if let Some(p) = previous {
                        models.insert(id.clone(), p.clone());
                    }
                    failures.insert(id, (failure, st));
                }
            }
        }
        let files: Vec<(String, PathBuf)> =
            models.values().map(|l| (l.id.clone(), PathBuf::from(&l.file))).collect();
        let swept = sweeps::scan_sweeps(&self.dir, &sweep_dirs, &files, &old.sweep_cache);
        *self.inner.write().expect("registry lock") = Arc::new(Snapshot {
            models,
            failures,
            sweeps: swept.views,
            membership: swept.membership,
            sweep_cache: swept.cache,
        });
        self.scans.fetch_add(1, std::sync::atomic::Ordering::Release);
        changed
    }
}

/// A load error naming the file by its path under the models directory (`file`), never by an
/// absolute path: `/readyz` and `/api/models` show it to clients.
fn relative_error(e: &inspector_explain::ExplainError, file: &str) -> String {
    use inspector_explain::ExplainError as E;
    match e {
        E::Checkpoint { problem, .. } => format!("{file}: {problem}"),
        E::Io { source, .. } => format!("{file}: {source}"),
        other => format!("{file}: {other}"),
    }
}

/// Polls the directory every `interval` until the process ends.
pub async fn watch(registry: Arc<Registry>, interval: std::time::Duration) {
    loop {
        let r = registry.clone();
        let _ = tokio::task::spawn_blocking(move || r.refresh()).await;
        tokio::time::sleep(interval).await;
    }
}
