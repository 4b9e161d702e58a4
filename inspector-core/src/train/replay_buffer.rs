//! The replay buffer (SB3 `ReplayBuffer`, `optimize_memory_usage=False`): a ring of
//! transitions stored as flat f32 rows, sampled uniformly with replacement.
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

pub struct ReplayBuffer {
    capacity: usize,
    obs_dim: usize,
    act_dim: usize,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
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
            obs: Vec::new(),
            next_obs: Vec::new(),
            actions: Vec::new(),
            rewards: Vec::new(),
            dones: Vec::new(),
            steps: Vec::new(),
            pos: 0,
            len: 0,
        }
    }

    pub fn len(&self) -> usize {
        self.len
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
            self.obs.extend_from_slice(obs);
            self.next_obs.extend_from_slice(next_obs);
            self.actions.extend_from_slice(action);
            self.rewards.push(reward as f32);
            self.dones.push(done);
            self.steps.push(step);
            self.len += 1;
        } else {
            let (o, a) = (self.pos * self.obs_dim, self.pos * self.act_dim);
            self.obs[o..o + self.obs_dim].copy_from_slice(obs);
            self.next_obs[o..o + self.obs_dim].copy_from_slice(next_obs);
            self.actions[a..a + self.act_dim].copy_from_slice(action);
            self.rewards[self.pos] = reward as f32;
            self.dones[self.pos] = done;
            self.steps[self.pos] = step;
        }
        self.pos = (self.pos + 1) % self.capacity;
    }

    /// Observation row `i` (in storage order).
    pub fn observation(&self, i: usize) -> &[f32] {
        &self.obs[i * self.obs_dim..(i + 1) * self.obs_dim]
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
        let flat: Vec<f32> = idx.iter().flat_map(|&i| self.observation(i).iter().copied()).collect();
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
            obs.extend_from_slice(&self.obs[i * od..(i + 1) * od]);
            next_obs.extend_from_slice(&self.next_obs[i * od..(i + 1) * od]);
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
