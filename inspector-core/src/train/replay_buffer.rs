//! The replay buffer (SB3 `ReplayBuffer`, `optimize_memory_usage=False`): a ring of
//! transitions stored as flat rows, sampled uniformly with replacement.
//!
//! Observations are f32, or bytes for image observations ([`ReplayBuffer::with_pixel_storage`]:
//! SB3 likewise stores the observation space's uint8): a CarRacing transition is then 55 KB
//! instead of 221 KB.
//!
//! `dones` holds `terminated` only: a truncated (time-limit) transition bootstraps from its
//! next observation, as SB3's `handle_timeout_termination=True` arranges.

use rand::Rng;
use tch::{Device, Tensor};

/// A sampled mini-batch on the training device.
pub struct Batch {
    pub obs: Tensor,
    pub actions: Tensor,
    pub next_obs: Tensor,
    pub rewards: Tensor,
    pub dones: Tensor,
}

impl Batch {
    /// New handles to the same tensors (to move into another thread).
    pub fn handles(&self) -> Batch {
        Batch {
            obs: self.obs.shallow_clone(),
            actions: self.actions.shallow_clone(),
            next_obs: self.next_obs.shallow_clone(),
            rewards: self.rewards.shallow_clone(),
            dones: self.dones.shallow_clone(),
        }
    }
}

/// Observation rows: f32, or pixels 0–255 as bytes.
pub enum ObsStore {
    F32(Vec<f32>),
    U8(Vec<u8>),
}

impl ObsStore {
    fn push(&mut self, row: &[f32]) {
        match self {
            ObsStore::F32(v) => v.extend_from_slice(row),
            ObsStore::U8(v) => v.extend(row.iter().map(|&x| pixel(x))),
        }
    }
    fn set(&mut self, at: usize, row: &[f32]) {
        match self {
            ObsStore::F32(v) => v[at..at + row.len()].copy_from_slice(row),
            ObsStore::U8(v) => v[at..at + row.len()].iter_mut().zip(row).for_each(|(d, &x)| *d = pixel(x)),
        }
    }
    fn extend_into(&self, at: usize, len: usize, out: &mut Vec<f32>) {
        match self {
            ObsStore::F32(v) => out.extend_from_slice(&v[at..at + len]),
            ObsStore::U8(v) => out.extend(v[at..at + len].iter().map(|&b| b as f32)),
        }
    }
}

/// A pixel value as a byte (frames hold whole numbers in [0, 255]).
fn pixel(x: f32) -> u8 {
    x.round().clamp(0.0, 255.0) as u8
}

/// A buffer's filled rows, field by field in storage order, and the next row to overwrite:
/// what the resume sidecar saves (trainer/run_state.rs) and [`ReplayBuffer::from_rows`] takes.
pub struct BufferRows<'a> {
    pub obs: &'a ObsStore,
    pub next_obs: &'a ObsStore,
    pub actions: &'a [f32],
    pub rewards: &'a [f32],
    pub dones: &'a [f32],
    pub steps: &'a [u64],
    pub pos: usize,
}

pub struct ReplayBuffer {
    capacity: usize,
    obs_dim: usize,
    act_dim: usize,
    obs: ObsStore,
    next_obs: ObsStore,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    dones: Vec<f32>,
    /// Env step at which each transition's observation was seen (prototype sources).
    steps: Vec<u64>,
    /// Next row to overwrite once the ring is full.
    pos: usize,
    len: usize,
}

impl ReplayBuffer {
    /// Memory grows with use up to `capacity` transitions.
    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize) -> Self {
        Self {
            capacity,
            obs_dim,
            act_dim,
            obs: ObsStore::F32(Vec::new()),
            next_obs: ObsStore::F32(Vec::new()),
            actions: Vec::new(),
            rewards: Vec::new(),
            dones: Vec::new(),
            steps: Vec::new(),
            pos: 0,
            len: 0,
        }
    }

    /// Stores observations as bytes: for frames whose values are whole numbers in [0, 255]
    /// (others would be rounded and clamped). Call before adding anything.
    pub fn with_pixel_storage(mut self) -> Self {
        debug_assert!(self.is_empty());
        self.obs = ObsStore::U8(Vec::new());
        self.next_obs = ObsStore::U8(Vec::new());
        self
    }

    pub fn len(&self) -> usize {
        self.len
    }
    pub fn capacity(&self) -> usize {
        self.capacity
    }
    /// (observation, action) dimensions of a row.
    pub fn dims(&self) -> (usize, usize) {
        (self.obs_dim, self.act_dim)
    }
    pub fn has_pixel_storage(&self) -> bool {
        matches!(self.obs, ObsStore::U8(_))
    }

    /// Bytes one transition takes: two observations, the action, reward, done and step.
    pub fn row_bytes(obs_dim: usize, act_dim: usize, pixels: bool) -> u64 {
        let obs_bytes = if pixels { 1 } else { 4 };
        (2 * obs_dim * obs_bytes + act_dim * 4 + 4 + 4 + 8) as u64
    }

    /// The filled rows (only those: a buffer of a million rows holding a thousand saves a
    /// thousand).
    pub fn rows(&self) -> BufferRows<'_> {
        BufferRows {
            obs: &self.obs,
            next_obs: &self.next_obs,
            actions: &self.actions,
            rewards: &self.rewards,
            dones: &self.dones,
            steps: &self.steps,
            pos: self.pos,
        }
    }

    /// A buffer of `capacity` rows holding what [`Self::rows`] gave; every field must have
    /// the same number of rows (at most `capacity`), or the reason why not is returned.
    #[allow(clippy::too_many_arguments)]
    pub fn from_rows(
        capacity: usize,
        obs_dim: usize,
        act_dim: usize,
        obs: ObsStore,
        next_obs: ObsStore,
        actions: Vec<f32>,
        rewards: Vec<f32>,
        dones: Vec<f32>,
        steps: Vec<u64>,
        pos: usize,
    ) -> Result<Self, String> {
        let len = rewards.len();
        let rows = |s: &ObsStore| match s {
            ObsStore::F32(v) => (v.len(), true),
            ObsStore::U8(v) => (v.len(), false),
        };
        let ((o, of), (n, nf)) = (rows(&obs), rows(&next_obs));
        let fits = len <= capacity
            && of == nf
            && o == len * obs_dim
            && n == len * obs_dim
            && actions.len() == len * act_dim
            && dones.len() == len
            && steps.len() == len
            && (pos == len % capacity.max(1) || (len == capacity && pos < capacity));
        if !fits {
            return Err(format!(
                "replay buffer rows do not fit together ({len} rewards, {o} and {n} observation values, \
                 {} actions, {} dones, {} steps, next row {pos}) for {obs_dim}-dim observations, \
                 {act_dim}-dim actions and {capacity} rows",
                actions.len(),
                dones.len(),
                steps.len()
            ));
        }
        Ok(Self { capacity, obs_dim, act_dim, obs, next_obs, actions, rewards, dones, steps, pos, len })
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Stores one transition; `action` is in the policy's [-1, 1] units.
    pub fn add(
        &mut self,
        obs: &[f32],
        next_obs: &[f32],
        action: &[f32],
        reward: f64,
        terminated: bool,
        step: u64,
    ) {
        debug_assert_eq!(obs.len(), self.obs_dim);
        debug_assert_eq!(action.len(), self.act_dim);
        let done = if terminated { 1.0 } else { 0.0 };
        if self.len < self.capacity {
            self.obs.push(obs);
            self.next_obs.push(next_obs);
            self.actions.extend_from_slice(action);
            self.rewards.push(reward as f32);
            self.dones.push(done);
            self.steps.push(step);
            self.len += 1;
        } else {
            let (o, a) = (self.pos * self.obs_dim, self.pos * self.act_dim);
            self.obs.set(o, obs);
            self.next_obs.set(o, next_obs);
            self.actions[a..a + self.act_dim].copy_from_slice(action);
            self.rewards[self.pos] = reward as f32;
            self.dones[self.pos] = done;
            self.steps[self.pos] = step;
        }
        self.pos = (self.pos + 1) % self.capacity;
    }

    /// Observation row `i` (in storage order).
    pub fn observation(&self, i: usize) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.obs_dim);
        self.obs.extend_into(i * self.obs_dim, self.obs_dim, &mut out);
        out
    }

    /// The env step at which row `i`'s observation was seen.
    pub fn step_of(&self, i: usize) -> u64 {
        self.steps[i]
    }

    /// Up to `n` distinct stored rows, chosen uniformly (all rows when `n >= len`).
    pub fn distinct_indices(&self, n: usize, rng: &mut impl Rng) -> Vec<usize> {
        if n >= self.len {
            return (0..self.len).collect();
        }
        rand::seq::index::sample(rng, self.len, n).into_vec()
    }

    /// The rows of the `n` most recently added transitions (all rows when `n >= len`).
    pub fn recent_indices(&self, n: usize) -> Vec<usize> {
        let n = n.min(self.len);
        let end = if self.len < self.capacity { self.len } else { self.pos };
        (0..n).map(|k| (end + self.capacity - n + k) % self.capacity).collect()
    }

    /// Observations of rows `idx` as a [len, obs_dim] tensor.
    pub fn observations(&self, idx: &[usize], device: Device) -> Tensor {
        let mut flat = Vec::with_capacity(idx.len() * self.obs_dim);
        for &i in idx {
            self.obs.extend_into(i * self.obs_dim, self.obs_dim, &mut flat);
        }
        Tensor::from_slice(&flat).view([idx.len() as i64, self.obs_dim as i64]).to_device(device)
    }

    /// Uniform sample of `batch_size` transitions with replacement.
    pub fn sample(&self, batch_size: usize, rng: &mut impl Rng, device: Device) -> Batch {
        assert!(self.len > 0, "sampling from an empty replay buffer");
        let (od, ad) = (self.obs_dim, self.act_dim);
        let mut obs = Vec::with_capacity(batch_size * od);
        let mut next_obs = Vec::with_capacity(batch_size * od);
        let mut actions = Vec::with_capacity(batch_size * ad);
        let mut rewards = Vec::with_capacity(batch_size);
        let mut dones = Vec::with_capacity(batch_size);
        for _ in 0..batch_size {
            let i = rng.gen_range(0..self.len);
            self.obs.extend_into(i * od, od, &mut obs);
            self.next_obs.extend_into(i * od, od, &mut next_obs);
            actions.extend_from_slice(&self.actions[i * ad..(i + 1) * ad]);
            rewards.push(self.rewards[i]);
            dones.push(self.dones[i]);
        }
        let b = batch_size as i64;
        let t = |v: &[f32], w: usize| Tensor::from_slice(v).view([b, w as i64]).to_device(device);
        Batch {
            obs: t(&obs, od),
            actions: t(&actions, ad),
            next_obs: t(&next_obs, od),
            rewards: t(&rewards, 1),
            dones: t(&dones, 1),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn ring_overwrites_oldest_and_samples_stored_rows() {
        let mut rb = ReplayBuffer::new(3, 1, 1);
        for k in 0..5 {
            let x = k as f32;
            rb.add(&[x], &[x + 0.5], &[-x], x as f64, k == 4, k as u64);
        }
        assert_eq!(rb.len(), 3);
        // Rows 0 and 1 were overwritten by transitions 3 and 4.
        let stored: Vec<f32> = (0..3).map(|i| rb.observation(i)[0]).collect();
        // Pixel storage gives back the same whole numbers.
        let mut px = ReplayBuffer::new(2, 2, 1).with_pixel_storage();
        px.add(&[0.0, 255.0], &[17.0, 3.0], &[0.5], 1.0, false, 0);
        assert_eq!(
            (px.observation(0), px.sample(1, &mut rand::thread_rng(), Device::Cpu).next_obs.size()),
            (vec![0.0, 255.0], vec![1, 2])
        );
        assert_eq!(stored, vec![3.0, 4.0, 2.0]);
        assert_eq!((rb.step_of(0), rb.step_of(2)), (3, 2));
        // Most recent last: transitions 3 and 4, then all three.
        assert_eq!(rb.recent_indices(2), vec![0, 1]);
        assert_eq!(rb.recent_indices(9), vec![2, 0, 1]);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let batch = rb.sample(64, &mut rng, Device::Cpu);
        let obs = Vec::<f32>::try_from(batch.obs.flatten(0, -1)).unwrap();
        let next = Vec::<f32>::try_from(batch.next_obs.flatten(0, -1)).unwrap();
        let done = Vec::<f32>::try_from(batch.dones.flatten(0, -1)).unwrap();
        for ((o, n), d) in obs.iter().zip(&next).zip(&done) {
            assert!([2.0, 3.0, 4.0].contains(o));
            assert_eq!(*n, o + 0.5);
            assert_eq!(*d, if *o == 4.0 { 1.0 } else { 0.0 });
        }
    }
}
