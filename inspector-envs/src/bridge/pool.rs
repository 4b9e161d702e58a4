//! The process-wide worker pool: the [`super::GymEnv`] handles of one Gymnasium id share one
//! worker (each handle is a copy in it), so an evaluation with 30 env copies starts one Python
//! process, not 30. Entries are weak: the worker goes when its last handle drops.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, MutexGuard, OnceLock, Weak};

use super::batch::GymBridge;
use crate::EnvError;

/// A worker shared by the handles of one env id in this process.
pub(super) struct SharedBridge(Mutex<GymBridge>);

impl SharedBridge {
    /// The bridge; a handle that panicked while holding it leaves it usable (the worker's own
    /// state is what tells whether it still works).
    pub(super) fn lock(&self) -> MutexGuard<'_, GymBridge> {
        self.0.lock().unwrap_or_else(|p| p.into_inner())
    }
}

fn pool() -> &'static Mutex<HashMap<String, Weak<SharedBridge>>> {
    static POOL: OnceLock<Mutex<HashMap<String, Weak<SharedBridge>>>> = OnceLock::new();
    POOL.get_or_init(Default::default)
}

/// A new copy of `gym_id` in this process's worker for it, or in a fresh worker when none is
/// running or the running one cannot add a copy (it died). Returns the worker and the copy.
pub(super) fn new_copy(gym_id: &str) -> Result<(Arc<SharedBridge>, u32), EnvError> {
    let mut pool = pool().lock().unwrap_or_else(|p| p.into_inner());
    if let Some(shared) = pool.get(gym_id).and_then(Weak::upgrade) {
        let added = shared.lock().add_copy();
        if let Ok(index) = added {
            return Ok((shared, index));
        }
    }
    let bridge = GymBridge::spawn(gym_id, 1)?;
    let shared = Arc::new(SharedBridge(Mutex::new(bridge)));
    pool.retain(|_, w| w.strong_count() > 0);
    pool.insert(gym_id.to_string(), Arc::downgrade(&shared));
    Ok((shared, 0))
}
