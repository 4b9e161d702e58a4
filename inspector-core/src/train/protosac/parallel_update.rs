//! ProtoSAC's gradient step on the two-thread machinery that SAC's uses (train/two_thread.rs):
//! the twin critics — nearly all of the update's arithmetic — run by hand, one on each thread;
//! autograd keeps the small rest (f_s, f_a, the ProtoActor and its losses, eq. 8–16), on one
//! intra-op thread, so that their math has one implementation. Same step as
//! `ProtoSacAgent::gradient_step` (a test holds them equal); vector observations on the CPU
//! without gSDE.

use super::ProtoSacAgent;
use crate::policy::critic::TwinCritic;
use crate::train::agent::UpdateStats;
use crate::train::bellman::soft_target;
use crate::train::flat_adam::FlatParams;
use crate::train::replay_buffer::Batch;
use crate::train::two_thread::{run_in_parallel, TwinViews, UpdatePool};
use tch::{Device, Kind, Tensor};

/// Views of the twin critics and the critic group's gradient buffer, built once.
pub(super) struct ParallelUpdate {
    pool: UpdatePool,
    twins: TwinViews,
    critic_grads: FlatParams,
    /// The critic group's parameters before the twin MLP's: f_s's and f_a's, whose gradients
    /// autograd computes from ∂L_Q/∂[z, f_a(a)].
    n_encoders: usize,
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
        Some(Self { pool: UpdatePool::new(), twins, critic_grads, n_encoders })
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
        // 1. a ~ π(z) on the detached latent of s; z keeps its graph for the critic loss.
        let z = self.critic.encoder.forward(&batch.obs);
        let proto = self.actor.forward(&z.detach());
        let (actions_pi, log_prob) = self.sample(&proto, &z);

        // 2. α, read before its update (see `gradient_step`).
        let ent_coef = self.entropy.value();
        let mean_log_prob = log_prob.detach().mean(Kind::Float).double_value(&[]);
        let ent_coef_loss = self.entropy.update(mean_log_prob);

        // 3. Soft Bellman target (eq. 4): online f_s for π(s'), target f_s for Q̄, the target
        // critics one on each thread.
        let target_q = tch::no_grad(|| {
            let next_z = self.critic.encoder.forward(&batch.next_obs);
            let (next_actions, next_log_prob) = self.sample(&self.actor.forward(&next_z), &next_z);
            let next_zt = self.critic_target.encoder.forward(&batch.next_obs);
            let x_next = Tensor::cat(&[next_zt, self.critic_target.action_encoder.forward(&next_actions)], 1);
            let next_q = p.twins.target_min_q(x_next);
            soft_target(&batch.rewards, &batch.dones, self.hp.gamma, &next_q, &next_log_prob, ent_coef)
        });

        // 4. Critic loss (eq. 5): the twin MLP by hand gives its gradients and ∂L_Q/∂x for
        // x = [z, f_a(a)]; autograd carries ∂L_Q/∂x back into f_s and f_a ((x · g).sum() has
        // that gradient). Then one Adam step over the whole group, in two halves.
        let x = Tensor::cat(&[&z, &self.critic.action_encoder.forward(&batch.actions)], 1);
        let (critic_loss, g_x) = p.twins.critic_step(x.detach(), target_q, true);
        let g_x = g_x.expect("input gradient requested");
        let encoders: Vec<Tensor> =
            self.critic_opt.group.params[..p.n_encoders].iter().map(|t| t.shallow_clone()).collect();
        let grads = Tensor::run_backward(&[(&x * &g_x).sum(Kind::Float)], &encoders, false, false);
        tch::no_grad(|| {
            for (view, g) in p.critic_grads.params[..p.n_encoders].iter().zip(&grads) {
                view.shallow_clone().copy_(g);
            }
        });
        run_in_parallel(self.critic_opt.step_in_parts(&p.critic_grads.flat, 2));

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
