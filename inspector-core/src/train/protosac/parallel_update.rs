//! ProtoSAC's gradient step on the two-thread machinery that SAC's uses (train/two_thread.rs):
//! the twin critics — nearly all of the update's arithmetic — run by hand, one on each thread;
//! autograd keeps the small rest (f_s, f_a, the ProtoActor and its losses, eq. 8–16), on one
//! intra-op thread, so that their math has one implementation. Same step as
//! `ProtoSacAgent::gradient_step` (a test holds them equal); vector observations on the CPU
//! without gSDE.

use super::{policy_on_latent, ProtoSacAgent};
use crate::policy::critic::TwinCritic;
use crate::train::agent::UpdateStats;
use crate::train::bellman::soft_target;
use crate::train::flat_adam::FlatParams;
use crate::train::replay_buffer::Batch;
use crate::train::two_thread::{TwinViews, UpdatePool};
use tch::{Device, Kind, Tensor};

/// Views of the twin critics and the critic group's gradient buffer, built once.
pub(super) struct ParallelUpdate {
    pool: UpdatePool,
    twins: TwinViews,
    critic_grads: FlatParams,
    /// The critic group's parameters before the twin MLP's: f_s's and f_a's, whose gradients
    /// autograd computes from ∂L_Q/∂[z, f_a(a)].
    n_encoders: usize,
    /// The group's elements: f_s's and f_a's, then the twin MLP's (Adam runs them apart).
    ranges: [std::ops::Range<i64>; 2],
}

impl ParallelUpdate {
    /// `None` where it does not apply: a CUDA device, image observations (the CNN), gSDE.
    pub(super) fn new(agent: &ProtoSacAgent) -> Option<Self> {
        if agent.device != Device::Cpu || agent.sde.is_some() || agent.critic.encoder.image.is_some() {
            return None;
        }
        let critic_grads = agent.critic_opt.group.zeros_like();
        // ProtoCritic::parameters: f_s's layers, f_a's weight and bias, then the twin MLP.
        let n_encoders = agent.critic.encoder.parameters().len() + 2;
        let n_layers = agent.critic.q.weights.len();
        let (gw, gb) = critic_grads.params[n_encoders..].split_at(n_layers);
        let twins = TwinViews {
            critics: [agent.critic.q.member(0), agent.critic.q.member(1)],
            targets: [agent.critic_target.q.member(0), agent.critic_target.q.member(1)],
            grads: [TwinCritic::member_of(gw, gb, 0), TwinCritic::member_of(gw, gb, 1)],
        };
        let n_front: i64 = critic_grads.params[..n_encoders].iter().map(|t| t.numel() as i64).sum();
        let ranges = [0..n_front, n_front..critic_grads.numel()];
        Some(Self { pool: UpdatePool::new(), twins, critic_grads, n_encoders, ranges })
    }
}

impl ProtoSacAgent {
    /// One gradient step through [`ParallelUpdate`]; `None` when this agent has none (or its
    /// thread pool could not start), and the caller runs the autograd update.
    pub(super) fn update_parallel(&mut self, batch: &Batch) -> Option<UpdateStats> {
        let pool = self.parallel.as_mut()?.pool.get()?;
        let batch = batch.handles();
        Some(pool.install(move || self.parallel_step(&batch)))
    }

    /// The update on a pool thread, in `gradient_step`'s order.
    fn parallel_step(&mut self, batch: &Batch) -> UpdateStats {
        let p = self.parallel.as_ref().expect("update_parallel checked");
        // The views are of the networks' own storage (loading copies in place).
        debug_assert!(
            p.twins.critics[0].layers[0].w.data_ptr() == self.critic.q.weights[0].data_ptr()
                && p.twins.targets[0].layers[0].w.data_ptr() == self.critic_target.q.weights[0].data_ptr(),
            "stale parameter views"
        );
        let actor_phase = self.actor_phase();
        let (b, act_dim) = (batch.obs.size()[0], self.act_dim);
        let opts = (Kind::Float, self.device);
        // ξ for a ~ π(s), then for a' ~ π(s'): `gradient_step` draws them in this order.
        let noise_pi = Tensor::randn([b, act_dim], opts);
        let noise_next = Tensor::randn([b, act_dim], opts);

        // 1. a ~ π(z) on the detached latent of s, z = f_s(s) keeping its graph for the critic
        // loss (autograd on: the first half of a `rayon::join` runs on this thread) | the
        // Bellman target's inputs (eq. 4): a' ~ π(f_s(s')) and x' = [f̄_s(s'), f̄_a(a')].
        // Handles to move into the threads (`ParallelUpdate::new` checked: no CNN).
        let state_encoder = || self.critic.encoder.handles().expect("no CNN");
        let (encoder, actor, obs) = (state_encoder(), self.actor.handles(), batch.obs.shallow_clone());
        let (encoder2, actor2, next_obs) =
            (state_encoder(), self.actor.handles(), batch.next_obs.shallow_clone());
        let target_encoder = self.critic_target.encoder.handles().expect("no CNN");
        let target_fa = self.critic_target.action_encoder.handles();
        let next_obs2 = batch.next_obs.shallow_clone();
        let ((z, proto, actions_pi, log_prob), (x_next, next_log_prob)) = rayon::join(
            move || {
                let (z, proto) = policy_on_latent(&encoder, &actor, &obs);
                let (actions, log_prob) = proto.dist().squash_with_log_prob(&noise_pi);
                (z, proto, actions, log_prob)
            },
            move || {
                tch::no_grad(|| {
                    let next_z = encoder2.forward(&next_obs);
                    let (next_actions, next_log_prob) =
                        actor2.forward(&next_z).dist().squash_with_log_prob(&noise_next);
                    let next_zt = target_encoder.forward(&next_obs2);
                    let next_fa = target_fa.forward(&next_actions);
                    (Tensor::cat(&[next_zt, next_fa], 1), next_log_prob)
                })
            },
        );

        // 2. α, read before its update (see `gradient_step`).
        let ent_coef = self.entropy.value();
        let mean_log_prob = log_prob.detach().mean(Kind::Float).double_value(&[]);
        let ent_coef_loss = self.entropy.update(mean_log_prob);

        // 3. y = r + γ(1 − d)(min_i Q̄_i(x') − α log π(a'|s')), the target critics one on each
        // thread.
        let next_q = p.twins.target_min_q(x_next);
        let target_q =
            soft_target(&batch.rewards, &batch.dones, self.hp.gamma, &next_q, &next_log_prob, ent_coef);

        // 4. Critic loss (eq. 5): the twin MLP by hand gives its gradients and ∂L_Q/∂x for
        // x = [z, f_a(a)]; autograd carries ∂L_Q/∂x back into f_s and f_a ((x · g).sum() has
        // that gradient) and Adam steps f_s and f_a on this thread, while the other thread runs
        // Adam on the twin MLP's part of the group.
        let x = Tensor::cat(&[&z, &self.critic.action_encoder.forward(&batch.actions)], 1);
        let (critic_loss, g_x) = p.twins.critic_step(x.detach(), target_q, true);
        let surrogate = (&x * g_x.expect("input gradient requested")).sum(Kind::Float);
        let encoders: Vec<Tensor> =
            self.critic_opt.group.params[..p.n_encoders].iter().map(|t| t.shallow_clone()).collect();
        let mut parts = self.critic_opt.step_in_ranges(&p.critic_grads.flat, &p.ranges).into_iter();
        let (front, twin_mlp) = (parts.next().expect("two ranges"), parts.next().expect("two ranges"));
        let front_grads: Vec<Tensor> =
            p.critic_grads.params[..p.n_encoders].iter().map(|t| t.shallow_clone()).collect();
        rayon::join(
            move || {
                // Backward needs no grad mode; the graph was built above.
                let grads = Tensor::run_backward(&[&surrogate], &encoders, false, false);
                tch::no_grad(|| {
                    for (view, g) in front_grads.iter().zip(&grads) {
                        view.shallow_clone().copy_(g);
                    }
                    front.run();
                })
            },
            move || twin_mlp.run(),
        );

        // 5. The actor's step (eq. 16) through the updated critics: the twin MLP by hand gives
        // g = ∂(−mean min_i Q_i)/∂f_a(a_π), and (f_a(a_π) · g).sum() carries it through f_a
        // into the actor's parameters with the gradient of L_π's −min Q term.
        let mut stats = UpdateStats {
            critic_loss,
            ent_coef,
            ent_coef_loss,
            entropy: -mean_log_prob,
            ..Default::default()
        };
        if actor_phase || self.proto_hp.tau_in_warmup {
            let z_new = self.encode(&batch.obs);
            let fa_pi = self.critic.action_encoder.forward(&actions_pi);
            let tail = fa_pi.size()[1];
            let (min_q, g_fa) = p.twins.min_q_and_tail_grad(Tensor::cat(&[&z_new, &fa_pi.detach()], 1), tail);
            let entropy_term = (log_prob.unsqueeze(-1) * ent_coef).mean(Kind::Float);
            let value = tch::no_grad(|| {
                (log_prob.detach().unsqueeze(-1) * ent_coef - &min_q).mean(Kind::Float).double_value(&[])
            });
            let policy_loss = entropy_term + (&fa_pi * &g_fa).sum(Kind::Float);
            self.actor_step(policy_loss, value, &proto, ent_coef, actor_phase, &mut stats);
        }

        // 6. Targets.
        self.count_update_and_polyak();
        stats
    }
}
