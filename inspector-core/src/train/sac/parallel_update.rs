//! SAC's gradient step for vector observations, with its gradients written out by hand and
//! its work split over two threads (the two critics, and the two GEMMs of each layer's
//! backward, are independent), so that an update does not wait in torch's OpenMP barriers.
//! Same math as `SacAgent::update_autograd` (eq. 4–6, SB3's order; a test holds them equal).
//! The shared machinery: train/two_thread.rs; details: docs/training-speed.md.

use super::SacAgent;
use crate::policy::actor::SacActor;
use crate::policy::critic::TwinCritic;
use crate::policy::dense_stack::{DenseStack, Trace};
use crate::policy::squashed_gaussian::SquashedGaussian;
use crate::train::agent::UpdateStats;
use crate::train::bellman::soft_target;
use crate::train::flat_adam::FlatParams;
use crate::train::replay_buffer::Batch;
use crate::train::two_thread::{join, run_in_parallel, TwinViews, UpdatePool};
use tch::{Device, Kind, Tensor};

/// Views of the agent's networks and its gradient buffers, built once.
pub(super) struct ParallelUpdate {
    pool: UpdatePool,
    actor: DenseStack,
    actor_grads: FlatParams,
    actor_grad_layers: DenseStack,
    twins: TwinViews,
    critic_grads: FlatParams,
}

impl ParallelUpdate {
    /// `None` where the hand-written gradients do not apply: image observations, gSDE, a
    /// number of critics other than two, or a CUDA device (where one stream runs it all).
    pub(super) fn new(agent: &SacAgent) -> Option<Self> {
        if agent.device != Device::Cpu || agent.critic.n_critics != 2 || agent.critic_features.is_some() {
            return None;
        }
        let actor = agent.actor.dense_stack()?;
        let actor_grads = agent.actor_opt.group.zeros_like();
        let actor_grad_layers = DenseStack::from_linear_params(&actor_grads.params);
        let critic_grads = agent.critic_opt.group.zeros_like();
        let n_layers = agent.critic.weights.len();
        let (gw, gb) = critic_grads.params.split_at(n_layers);
        let twins = TwinViews {
            critics: [agent.critic.member(0), agent.critic.member(1)],
            targets: [agent.critic_target.member(0), agent.critic_target.member(1)],
            grads: [TwinCritic::member_of(gw, gb, 0), TwinCritic::member_of(gw, gb, 1)],
        };
        Some(Self { pool: UpdatePool::new(), actor, actor_grads, actor_grad_layers, twins, critic_grads })
    }
}

/// a ~ π(s) with log π, and what the actor's backward needs.
struct ActorSample {
    trace: Trace,
    head: Tensor,
    dist: SquashedGaussian,
    noise: Tensor,
    action: Tensor,
    log_prob: Tensor,
}

impl ActorSample {
    fn draw(actor: &DenseStack, obs: &Tensor, noise: Tensor, act_dim: i64) -> Self {
        let (head, trace) = actor.forward_traced(obs);
        let (dist, action, log_prob) = squash(&head, &noise, act_dim);
        Self { trace, head, dist, noise, action, log_prob }
    }
}

/// The distribution of the actor head's output, and the action and log π drawn with `noise`.
fn squash(head: &Tensor, noise: &Tensor, act_dim: i64) -> (SquashedGaussian, Tensor, Tensor) {
    let dist = SacActor::dist_of_head(head, act_dim);
    let (action, log_prob) = dist.squash_with_log_prob(noise);
    (dist, action, log_prob)
}

impl SacAgent {
    /// One gradient step through [`ParallelUpdate`]; `None` when this agent has none (or its
    /// thread pool could not start), and the caller runs the autograd update.
    pub(super) fn update_parallel(&mut self, batch: &Batch) -> Option<UpdateStats> {
        let pool = self.parallel.as_mut()?.pool.get()?;
        let batch = batch.handles();
        Some(pool.install(move || tch::no_grad(|| self.parallel_step(&batch))))
    }

    /// The update on a pool thread (see the module doc for the phases).
    fn parallel_step(&mut self, batch: &Batch) -> UpdateStats {
        let p = self.parallel.as_ref().expect("update_parallel checked");
        // The views are of the networks' own storage: loading copies in place, and only
        // `SacAgent::new` re-points parameters (before these views were taken).
        debug_assert!(
            p.actor.layers[0].w.data_ptr() == self.actor.latent_pi.layers[0].weight.data_ptr()
                && p.twins.critics[0].layers[0].w.data_ptr() == self.critic.weights[0].data_ptr()
                && p.twins.targets[0].layers[0].w.data_ptr() == self.critic_target.weights[0].data_ptr(),
            "stale parameter views"
        );
        let (b, act_dim) = (batch.obs.size()[0], self.act_dim);
        let opts = (Kind::Float, self.device);
        // ξ for a ~ π(s), then for a' ~ π(s'): the autograd update draws them in this order.
        let noise_pi = Tensor::randn([b, act_dim], opts);
        let noise_next = Tensor::randn([b, act_dim], opts);

        // 1. a ~ π(s) (kept for the actor step) | a' ~ π(s').
        let (actor, obs) = (p.actor.handles(), batch.obs.shallow_clone());
        let (actor2, next_obs) = (p.actor.handles(), batch.next_obs.shallow_clone());
        let (pi, (_, next_action, next_log_prob)) = join(
            move || ActorSample::draw(&actor, &obs, noise_pi, act_dim),
            // a' needs no backward: no trace kept.
            move || squash(&actor2.forward(&next_obs), &noise_next, act_dim),
        );

        // Entropy coefficient: α read before its update (as SB3).
        let ent_coef = self.entropy.value();
        let mean_log_prob = pi.log_prob.mean(Kind::Float).double_value(&[]);
        let ent_coef_loss = self.entropy.update(mean_log_prob);

        // 2. y = r + γ(1 − d)(min_i Q̄_i(s', a') − α log π(a'|s')) (eq. 4).
        let next_q = p.twins.target_min_q(Tensor::cat(&[&batch.next_obs, &next_action], 1));
        let y = soft_target(&batch.rewards, &batch.dones, self.hp.gamma, &next_q, &next_log_prob, ent_coef);

        // 3. L_Q = Σ_i ½ mean (Q_i(s, a) − y)² (eq. 5): both critics' gradients, then Adam.
        let (critic_loss, _) = p.twins.critic_step(Tensor::cat(&[&batch.obs, &batch.actions], 1), y, false);
        run_in_parallel(self.critic_opt.step_in_parts(&p.critic_grads.flat, 2));

        // 4. L_π = mean(α log π(a|s) − min_i Q_i(s, a)) through the updated critics (eq. 6):
        // ∂L_π/∂a from the critics, ∂L_π/∂log π = α/B.
        let (min_q, g_action) =
            p.twins.min_q_and_tail_grad(Tensor::cat(&[&batch.obs, &pi.action], 1), act_dim);
        let actor_loss = (pi.log_prob.unsqueeze(-1) * ent_coef - &min_q).mean(Kind::Float).double_value(&[]);
        let g_log_prob = Tensor::full([b], ent_coef / b as f64, opts);
        let (g_mean, g_log_std) = pi.dist.squash_backward(&pi.noise, &pi.action, &g_action, &g_log_prob);
        let g_head = SacActor::dist_of_head_backward(&pi.head, act_dim, &g_mean, &g_log_std);

        // 5. The actor's gradients | the Polyak update of the targets (SB3 does it after the
        // actor step; the actor step does not touch the critics, so the order is free).
        self.n_updates += 1;
        let polyak = self.n_updates.is_multiple_of(self.hp.target_update_interval as u64);
        let (actor, grads, trace) = (p.actor.handles(), p.actor_grad_layers.handles(), pi.trace);
        let (target, online, tau) =
            (self.target_flat.handles(), self.critic_opt.group.handles(), self.hp.tau);
        join(
            move || actor.backward(&trace, &g_head, Some(&grads.layers), false, true),
            move || polyak.then(|| target.polyak_update_from(&online, tau)),
        );
        run_in_parallel(self.actor_opt.step_in_parts(&p.actor_grads.flat, 2));

        UpdateStats {
            critic_loss,
            actor_loss,
            actor_updated: true,
            ent_coef,
            ent_coef_loss,
            entropy: -mean_log_prob,
            ..Default::default()
        }
    }
}
