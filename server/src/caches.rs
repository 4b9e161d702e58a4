//! Results that are costly to recompute (fidelity reports, rendered source states), keyed by
//! model id, model version and parameters. Bounded two ways: an entry of a model version that
//! is no longer served (the file was reloaded or deleted) is dropped — on every insert, and by
//! [`purge_every`] on the watcher's interval — and each cache holds at most
//! [`MAX_ENTRIES_PER_CACHE`] entries, the oldest dropped first (a client asking for every seed
//! cannot grow it without bound).

use crate::registry::Registry;
use std::collections::HashMap;
use std::fmt::Write;
use std::hash::Hash;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// The most entries one cache keeps.
pub const MAX_ENTRIES_PER_CACHE: usize = 256;

/// (model id, model version, parameters) → (value, insertion counter).
type Entries<P, V> = HashMap<(String, u64, P), (V, u64)>;

/// One cache: (model id, model version, parameters) → value.
pub struct VersionedCache<P, V> {
    entries: Mutex<Entries<P, V>>,
    /// Insertion counter: the entry with the smallest is the oldest.
    next: Mutex<u64>,
    cap: usize,
}

impl<P: Eq + Hash + Clone, V: Clone> VersionedCache<P, V> {
    pub fn new(cap: usize) -> Self {
        Self { entries: Mutex::default(), next: Mutex::new(0), cap: cap.max(1) }
    }

    pub fn get(&self, id: &str, version: u64, params: &P) -> Option<V> {
        let key = (id.to_string(), version, params.clone());
        self.entries.lock().expect("cache lock").get(&key).map(|(v, _)| v.clone())
    }

    /// Inserts, first dropping entries of versions `registry` no longer serves, then the oldest
    /// beyond the cap.
    pub fn insert(&self, registry: &Registry, id: &str, version: u64, params: P, value: V) {
        let seq = {
            let mut next = self.next.lock().expect("cache lock");
            *next += 1;
            *next
        };
        let mut entries = self.entries.lock().expect("cache lock");
        entries.retain(|(id, v, _), _| is_current(registry, id, *v));
        while entries.len() >= self.cap {
            let Some(oldest) = entries.iter().min_by_key(|(_, (_, s))| *s).map(|(k, _)| k.clone()) else {
                break;
            };
            entries.remove(&oldest);
        }
        entries.insert((id.to_string(), version, params), (value, seq));
    }

    /// Drops the entries of versions `registry` no longer serves.
    pub fn purge(&self, registry: &Registry) {
        self.entries.lock().expect("cache lock").retain(|(id, v, _), _| is_current(registry, id, *v));
    }

    pub fn len(&self) -> usize {
        self.entries.lock().expect("cache lock").len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Whether `registry` serves version `version` of model `id` now.
pub fn is_current(registry: &Registry, id: &str, version: u64) -> bool {
    registry.get(id).is_some_and(|l| l.version == version)
}

/// The server's caches.
pub struct Caches {
    /// (episodes, seed) → the fidelity report.
    pub fidelity: VersionedCache<(usize, u64), Arc<inspector_explain::fidelity::FidelityReport>>,
    /// prototype index → the PNG of its source state.
    pub state_png: VersionedCache<usize, Arc<Vec<u8>>>,
}

impl Default for Caches {
    fn default() -> Self {
        Self {
            fidelity: VersionedCache::new(MAX_ENTRIES_PER_CACHE),
            state_png: VersionedCache::new(MAX_ENTRIES_PER_CACHE),
        }
    }
}

impl Caches {
    pub fn purge(&self, registry: &Registry) {
        self.fidelity.purge(registry);
        self.state_png.purge(registry);
    }
}

/// The caches' sizes for `/metrics`.
pub struct CacheMetrics {
    pub caches: Arc<Caches>,
    pub registry: Arc<Registry>,
}

impl crate::metrics::Source for CacheMetrics {
    /// `protosac_cache_entries{cache}` (after a purge, so it counts only current versions).
    fn render(&self, out: &mut String) {
        self.caches.purge(&self.registry);
        let c = &self.caches;
        out.push_str("# HELP protosac_cache_entries Cached results of the model versions served now.\n");
        out.push_str("# TYPE protosac_cache_entries gauge\n");
        for (name, n) in [("fidelity", c.fidelity.len()), ("state_png", c.state_png.len())] {
            let _ = writeln!(out, "protosac_cache_entries{{cache=\"{name}\"}} {n}");
        }
    }
}

/// Drops stale cache entries (and stale pruning results) every `interval`, so a reloaded
/// model's old results go without waiting for the next insert.
pub async fn purge_every(state: crate::AppState, interval: Duration) {
    loop {
        tokio::time::sleep(interval).await;
        state.caches.purge(&state.registry);
        state.jobs.purge(&state.registry);
    }
}
