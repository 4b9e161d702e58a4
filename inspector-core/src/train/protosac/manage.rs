//! ProtoSAC's prototype management: when prototypes are chosen (at the start, when the warm-up
//! ends, every M episodes, every K updates), how (eq. 12 initialisation, τ-quantile
//! replacement, projection onto replay states), and what recordings see of them (snapshot,
//! drift). The schedule and its reasons: docs/protosac.md, "Training".

use super::ProtoSacAgent;
use crate::envs::BoxSpace;
use crate::train::agent::{AgentEvent, PrototypeChange, PrototypeContext, PrototypeSnapshot};
use crate::train::prototypes::{below_quantile, select_least_similar};
use crate::train::replay_buffer::ReplayBuffer;
use tch::{Device, Kind, Tensor};

/// Recordings: a prototype's usage is its mean weight P_i over this many most recent states.
const USAGE_STATES: usize = 1000;

impl ProtoSacAgent {
    /// [`crate::train::Agent::manage_prototypes`]: the events of this env step, in order.
    pub(super) fn manage(&mut self, ctx: &mut PrototypeContext) -> Vec<AgentEvent> {
        let mut events = Vec::new();
        let n = self.proto_hp.n_prototypes as usize;
        if ctx.buffer.len() < n {
            return events;
        }
        if !self.initialised_at_start {
            self.initialised_at_start = true;
            events.push(self.initialise(ctx, "start", false));
        }
        // The warm-up reshaped f_s: choose the prototypes again in the latent space the actor
        // will learn in. τ keeps what it learned in the warm-up (μ_i, σ_i have not moved).
        if self.actor_phase() && !self.initialised_after_warmup {
            self.initialised_after_warmup = true;
            self.last_replacement_episodes = ctx.episodes;
            events.push(self.initialise(ctx, "warm-up end", self.proto_hp.tau_in_warmup));
        }
        let m = self.proto_hp.replace_every_episodes;
        if ctx.episode_ended
            && self.initialised_after_warmup
            && m > 0
            && ctx.episodes >= self.last_replacement_episodes + m
        {
            self.last_replacement_episodes = ctx.episodes;
            events.extend(self.replace(ctx));
        }
        let k = self.proto_hp.project_every;
        if k > 0 && self.actor_phase() && self.n_updates > 0 && self.n_updates.is_multiple_of(k) {
            events.push(self.project(ctx));
        }
        events
    }

    /// [`crate::train::Agent::prototype_snapshot`]: τ, μ, σ, usage, sources and drift.
    pub(super) fn snapshot(
        &self,
        buffer: &ReplayBuffer,
        action_space: &BoxSpace,
    ) -> Option<PrototypeSnapshot> {
        let a = self.act_dim as usize;
        let flat =
            |t: &Tensor| Vec::<f32>::try_from(t.detach().to_device(Device::Cpu).flatten(0, -1)).expect("f32");
        let rows = |t: &Tensor| flat(t).chunks(a).map(<[f32]>::to_vec).collect::<Vec<_>>();
        let (tau, mu, sigma) =
            tch::no_grad(|| (self.actor.tau(), self.actor.mu.detach(), self.actor.sigma()));
        let mean_action = rows(&mu.tanh()).iter().map(|u| action_space.unscale(u)).collect();
        // Usage: mean P_i (eq. 10) over the most recent states.
        let recent = buffer.recent_indices(USAGE_STATES);
        let usage = if recent.is_empty() {
            Vec::new()
        } else {
            let z = self.encode(&buffer.observations(&recent, self.device));
            flat(&tch::no_grad(|| self.actor.forward(&z).weights.mean_dim(0, false, Kind::Float)))
        };
        let known = |i: usize| !self.source_states[i].is_empty();
        let n = self.source_states.len();
        Some(PrototypeSnapshot {
            updates: self.n_updates,
            tau: flat(&tau),
            mu: rows(&mu),
            sigma: rows(&sigma),
            mean_action,
            usage,
            usage_states: recent.len(),
            source_states: (0..n).map(|i| known(i).then(|| self.source_states[i].clone())).collect(),
            source_steps: (0..n).map(|i| known(i).then_some(self.source_steps[i])).collect(),
            drift: self.drift(buffer).map(|(_, d)| d),
        })
    }

    /// A pool of distinct replay rows with their encoded latents.
    fn candidate_pool(&self, ctx: &mut PrototypeContext) -> (Vec<usize>, Tensor, Tensor) {
        let idx = ctx.buffer.distinct_indices(self.proto_hp.candidate_pool, ctx.rng);
        let obs = ctx.buffer.observations(&idx, self.device);
        let z = self.encode(&obs);
        (idx, obs, z)
    }

    fn change(&self, index: usize, buffer: &ReplayBuffer, row: usize) -> PrototypeChange {
        let old = &self.source_states[index];
        PrototypeChange {
            index,
            old_source_state: (!old.is_empty()).then(|| old.clone()),
            old_source_step: (!old.is_empty()).then_some(self.source_steps[index]),
            new_source_state: buffer.observation(row).to_vec(),
            new_source_step: buffer.step_of(row),
        }
    }

    /// Prototype `i` takes replay row `row` (latent `z`) as its source state. With a Gaussian
    /// it is a new prototype (that μ, σ and, unless `keep_tau`, a random τ from `tau_init`);
    /// without, a projection that moves p_i only. Returns the change for the event log.
    fn adopt(
        &mut self,
        i: usize,
        buffer: &ReplayBuffer,
        row: usize,
        z: &Tensor,
        gaussian: Option<(&Tensor, &Tensor)>,
        keep_tau: bool,
    ) -> PrototypeChange {
        let change = self.change(i, buffer, row);
        match gaussian {
            Some((mu, sigma)) => {
                let tau_range = (!keep_tau).then_some(self.proto_hp.tau_init);
                self.actor.set_prototype(i as i64, z, mu, sigma, tau_range);
            }
            None => tch::no_grad(|| self.actor.prototypes.get(i as i64).copy_(z)),
        }
        self.source_states[i] = buffer.observation(row).to_vec();
        self.source_steps[i] = buffer.step_of(row);
        change
    }

    /// Eq. 12 from an empty set: every prototype becomes an encoded replay state. `keep_tau`
    /// keeps the τ learned so far (the warm-up's, when τ learns there).
    fn initialise(&mut self, ctx: &mut PrototypeContext, reason: &str, keep_tau: bool) -> AgentEvent {
        let (idx, _obs, z) = self.candidate_pool(ctx);
        let n = self.proto_hp.n_prototypes as usize;
        let picks = select_least_similar(&self.actor, &z, None, n);
        let mut changes = Vec::new();
        for (i, &j) in picks.iter().enumerate() {
            let mu = self.actor.mu.get(i as i64).detach();
            let sigma = self.actor.sigma().get(i as i64).detach();
            changes.push(self.adopt(
                i,
                ctx.buffer,
                idx[j as usize],
                &z.get(j),
                Some((&mu, &sigma)),
                keep_tau,
            ));
        }
        AgentEvent::PrototypesInitialised { step: ctx.step, reason: reason.into(), changes }
    }

    /// Replaces prototypes with τ below the q-quantile by the replay states least similar to
    /// the kept set (eq. 12); each gets μ, σ of the current mixture at that state (eq. 10–11)
    /// and a fresh random τ.
    fn replace(&mut self, ctx: &mut PrototypeContext) -> Option<AgentEvent> {
        let tau: Vec<f64> = Vec::<f32>::try_from(self.actor.tau().detach().to_device(Device::Cpu))
            .expect("f32 tau")
            .into_iter()
            .map(f64::from)
            .collect();
        let (threshold, low) = below_quantile(&tau, self.proto_hp.replace_quantile);
        if low.is_empty() {
            return None;
        }
        let (idx, _obs, z) = self.candidate_pool(ctx);
        let keep: Vec<i64> = (0..tau.len() as i64).filter(|i| !low.contains(&(*i as usize))).collect();
        let kept =
            self.actor.prototypes.detach().index_select(0, &Tensor::from_slice(&keep).to_device(self.device));
        let picks = select_least_similar(&self.actor, &z, Some(&kept), low.len());
        // μ and σ "that would have been assigned had the state been encountered": the current
        // mixture, computed before any prototype changes.
        let picked_z = z.index_select(0, &Tensor::from_slice(&picks).to_device(self.device));
        let mixture = tch::no_grad(|| self.actor.forward(&picked_z));
        let mut changes = Vec::new();
        for (k, (&i, &j)) in low.iter().zip(&picks).enumerate() {
            let (mu, sigma) = (mixture.mean.get(k as i64), mixture.std.get(k as i64));
            changes.push(self.adopt(i, ctx.buffer, idx[j as usize], &z.get(j), Some((&mu, &sigma)), false));
        }
        Some(AgentEvent::PrototypesReplaced {
            step: ctx.step,
            episodes: ctx.episodes,
            tau_threshold: threshold,
            changes,
        })
    }

    /// For each prototype: the pool row nearest in latent space and that distance.
    fn nearest(&self, z: &Tensor) -> (Vec<i64>, Vec<f32>) {
        tch::no_grad(|| {
            let (d, _) = self.actor.similarity(&self.actor.prototypes.detach(), z);
            let (dist, arg) = d.min_dim(1, false);
            (
                Vec::<i64>::try_from(arg.to_device(Device::Cpu)).expect("i64"),
                Vec::<f32>::try_from(dist.to_device(Device::Cpu)).expect("f32"),
            )
        })
    }

    /// Drift: for each prototype, the nearest of up to `candidate_pool` evenly spaced encoded
    /// replay states (flattened [N, obs]) and the latent distance to it. `None` without data.
    pub(super) fn drift(&self, buffer: &ReplayBuffer) -> Option<(Vec<f32>, Vec<f32>)> {
        if buffer.is_empty() {
            return None;
        }
        let idx: Vec<usize> =
            (0..buffer.len()).step_by((buffer.len() / self.proto_hp.candidate_pool).max(1)).collect();
        let z = self.encode(&buffer.observations(&idx, self.device));
        let (arg, dist) = self.nearest(&z);
        let nearest: Vec<f32> =
            arg.iter().flat_map(|&j| buffer.observation(idx[j as usize]).to_vec()).collect();
        Some((nearest, dist))
    }

    /// ProtoPNet-style projection: each prototype moves onto its nearest encoded replay state.
    fn project(&mut self, ctx: &mut PrototypeContext) -> AgentEvent {
        let (idx, _obs, z) = self.candidate_pool(ctx);
        let (arg, _) = self.nearest(&z);
        let mut changes = Vec::new();
        for (i, &j) in arg.iter().enumerate() {
            changes.push(self.adopt(i, ctx.buffer, idx[j as usize], &z.get(j), None, false));
        }
        AgentEvent::PrototypesProjected { step: ctx.step, changes }
    }
}
