//! One ProtoSAC gradient step, in SAC's order (docs/protosac.md, "SAC's update"): α, the soft
//! Bellman target (eq. 4), the critic and encoder loss (eq. 5), then the actor loss
//! L = L_π + α L_ent + γ L_orth + γ L_τ (eq. 6, 13–16) and the Polyak targets. During the
//! critic-only warm-up (Korenkevych et al. 2024) only τ learns from L.

use super::{policy_on_latent, ProtoSacAgent};
use crate::policy::proto_actor::{ProtoActor, ProtoOutput};
use crate::train::agent::{Agent, UpdateStats};
use crate::train::bellman::{critic_loss, soft_target};
use crate::train::replay_buffer::Batch;
use tch::{Kind, Tensor};

impl ProtoSacAgent {
    /// [`crate::train::Agent::update`] through autograd: one step on `batch`.
    pub(super) fn gradient_step(&mut self, batch: &Batch) -> UpdateStats {
        let actor_phase = self.actor_phase();
        // 1. a ~ π(z) on the detached latent of s (gSDE: a new noise matrix per step, as SB3).
        self.reset_noise();
        let (z, proto) = policy_on_latent(&self.critic.encoder, &self.actor, &batch.obs);
        let (actions_pi, log_prob) = self.sample(&proto, &z);

        // 2. α, read before its update. It learns during the warm-up too (as SB3's loop would
        // with only the actor step skipped), so the actor phase starts with an α matched to
        // the policy's entropy rather than the initial 1.0, whose α·L_ent would flatten P.
        let ent_coef = self.entropy.value();
        let mean_log_prob = log_prob.detach().mean(Kind::Float).double_value(&[]);
        let ent_coef_loss = self.entropy.update(mean_log_prob);

        // 3. Soft Bellman target (eq. 4): online f_s for π(s'), target f_s for Q̄.
        let target_q: Tensor = tch::no_grad(|| {
            let next_z = self.critic.encoder.forward(&batch.next_obs);
            let (next_actions, next_log_prob) = self.sample(&self.actor.forward(&next_z), &next_z);
            let next_zt = self.critic_target.encoder.forward(&batch.next_obs);
            let next_q = self.critic_target.q_values(&next_zt, &next_actions).amin(0, false);
            soft_target(&batch.rewards, &batch.dones, self.hp.gamma, &next_q, &next_log_prob, ent_coef)
        });

        // 4. Critic (and encoder) loss (eq. 5).
        let q = self.critic.q_values(&z, &batch.actions);
        let critic_loss = critic_loss(&q, &target_q);
        self.critic_opt.backward_step(&critic_loss);

        // 5. Actor loss (eq. 16) through the updated critics; gradients go to the actor's
        // parameters only (∂Q/∂a flows through f_a and the MLP, no critic weight gradients).
        let mut stats = UpdateStats {
            critic_loss: critic_loss.double_value(&[]),
            ent_coef,
            ent_coef_loss,
            entropy: -mean_log_prob,
            ..Default::default()
        };
        // During the warm-up only τ learns (paper, section 4), from the same objective.
        if actor_phase || self.proto_hp.tau_in_warmup {
            let z_new = self.encode(&batch.obs);
            let min_q_pi = self.critic.q_values(&z_new, &actions_pi).amin(0, false);
            // L_π (eq. 6).
            let policy_loss = (log_prob.unsqueeze(-1) * ent_coef - min_q_pi).mean(Kind::Float);
            let value = policy_loss.double_value(&[]);
            self.actor_step(policy_loss, value, &proto, ent_coef, actor_phase, &mut stats);
        }
        self.count_update_and_polyak();
        stats
    }

    /// Step 6: counts the update; every `target_update_interval` updates the targets move
    /// by Polyak averaging (SB3 `polyak_update`).
    pub(super) fn count_update_and_polyak(&mut self) {
        self.n_updates += 1;
        if self.n_updates.is_multiple_of(self.hp.target_update_interval as u64) {
            self.target_flat.polyak_update_from(&self.critic_opt.group, self.hp.tau);
        }
    }

    /// The actor's step from L_π (or a loss with its gradient, `policy_loss`; its value
    /// `policy_loss_value`): L = L_π + α L_ent + γ L_orth + γ L_τ (eq. 13–16), one backward
    /// pass, then Adam on the actor and on τ̃ (τ̃ alone during the warm-up).
    pub(super) fn actor_step(
        &mut self,
        policy_loss: Tensor,
        policy_loss_value: f64,
        proto: &ProtoOutput,
        ent_coef: f64,
        actor_phase: bool,
        stats: &mut UpdateStats,
    ) {
        let ent_loss = ProtoActor::neg_entropy_loss(&proto.weights);
        let orth_loss = self.actor.orth_loss();
        let tau_loss = self.actor.tau_loss();
        let mut loss = policy_loss + self.proto_hp.reg_gamma * &tau_loss;
        if self.proto_hp.ent_loss {
            loss += ent_coef * &ent_loss;
        }
        if self.proto_hp.orth_loss {
            loss += self.proto_hp.reg_gamma * &orth_loss;
        }
        if actor_phase {
            // One backward pass for both groups, one Adam step each.
            let n = self.actor_opt.group.params.len();
            let params: Vec<Tensor> = self
                .actor_opt
                .group
                .params
                .iter()
                .chain(&self.tau_opt.group.params)
                .map(|p| p.shallow_clone())
                .collect();
            let grads = Tensor::run_backward(&[&loss], &params, false, false);
            self.actor_opt.step_with_grads(&grads[..n]);
            self.tau_opt.step_with_grads(&grads[n..]);
        } else {
            self.tau_opt.backward_step(&loss);
        }
        stats.actor_loss = policy_loss_value;
        stats.actor_updated = actor_phase;
        stats.tau_loss = Some(tau_loss.double_value(&[]));
        stats.orth_loss = Some(orth_loss.double_value(&[]));
        stats.ent_loss = Some(ent_loss.double_value(&[]));
    }
}
