//! ProtoSAC's gradient step on the two-thread machinery that SAC's uses (train/two_thread.rs),
//! with every gradient written out and no autograd: the twin critics (nearly all of the
//! arithmetic) one on each thread as SAC's, f_s and f_a as [`DenseStack`]s
//! (policy/encoders.rs), and the ProtoActor's mixture with its losses through
//! policy/mixture_grad.rs, whose forward is the serving model's. Same step as
//! `ProtoSacAgent::gradient_step` (a test holds them equal); vector observations on the CPU
//! without gSDE. Why: docs/training-speed.md, "ProtoSAC".

use super::ProtoSacAgent;
use crate::policy::critic::TwinCritic;
use crate::policy::dense_stack::{Dense, DenseStack};
use crate::policy::encoders::EncoderStack;
use crate::policy::mixture_grad::{MixtureBatch, MixtureParams, Regularisers};
use crate::policy::squashed_gaussian::SquashedGaussian;
use crate::train::agent::UpdateStats;
use crate::train::bellman::soft_target;
use crate::train::flat_adam::FlatParams;
use crate::train::replay_buffer::Batch;
use crate::train::two_thread::{join, TwinViews, UpdatePool};
use tch::{Device, Kind, Tensor};

/// Views of the critic side's networks and of the critic group's gradient buffer, built once.
pub(super) struct ParallelUpdate {
    pool: UpdatePool,
    twins: TwinViews,
    critic_grads: FlatParams,
    /// f_s and its gradient views.
    encoder: EncoderStack,
    encoder_grads: Vec<Dense>,
    /// f_a's linear layer (its ReLU is applied apart) and its gradient views.
    action_encoder: DenseStack,
    action_encoder_grads: Vec<Dense>,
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
        let n_state = agent.critic.encoder.parameters().len();
        let n_encoders = n_state + 2;
        let n_layers = agent.critic.q.weights.len();
        let params = &agent.critic_opt.group.params;
        let grads = &critic_grads.params;
        let (gw, gb) = grads[n_encoders..].split_at(n_layers);
        let twins = TwinViews {
            critics: [agent.critic.q.member(0), agent.critic.q.member(1)],
            targets: [agent.critic_target.q.member(0), agent.critic_target.q.member(1)],
            grads: [TwinCritic::member_of(gw, gb, 0), TwinCritic::member_of(gw, gb, 1)],
        };
        let n_front: i64 = grads[..n_encoders].iter().map(|t| t.numel() as i64).sum();
        Some(Self {
            pool: UpdatePool::new(),
            twins,
            encoder: EncoderStack::new(&params[..n_state]),
            encoder_grads: DenseStack::from_linear_params(&grads[..n_state]).layers,
            action_encoder: DenseStack::from_linear_params(&params[n_state..n_encoders]),
            action_encoder_grads: DenseStack::from_linear_params(&grads[n_state..n_encoders]).layers,
            ranges: [0..n_front, n_front..critic_grads.numel()],
            critic_grads,
        })
    }
}

impl ProtoSacAgent {
    /// One gradient step through [`ParallelUpdate`]; `None` when this agent has none (or its
    /// thread pool could not start), and the caller runs the autograd update.
    pub(super) fn update_parallel(&mut self, batch: &Batch) -> Option<UpdateStats> {
        let pool = self.parallel.as_mut()?.pool.get()?;
        let batch = batch.handles();
        Some(pool.install(move || tch::no_grad(|| self.parallel_step(&batch))))
    }

    /// The update on a pool thread, in `gradient_step`'s order.
    fn parallel_step(&mut self, batch: &Batch) -> UpdateStats {
        let p = self.parallel.as_ref().expect("update_parallel checked");
        // The views are of the networks' own storage (loading copies in place).
        debug_assert!(
            p.twins.critics[0].layers[0].w.data_ptr() == self.critic.q.weights[0].data_ptr()
                && p.twins.targets[0].layers[0].w.data_ptr() == self.critic_target.q.weights[0].data_ptr()
                && p.encoder.mlp.layers[0].w.data_ptr()
                    == self.critic.encoder.mlp.layers[0].weight.data_ptr(),
            "stale parameter views"
        );
        let actor_phase = self.actor_phase();
        let actor_learns = actor_phase || self.proto_hp.tau_in_warmup;
        let (b, act_dim) = (batch.obs.size()[0], self.act_dim);
        let opts = (Kind::Float, self.device);
        // ξ for a ~ π(s), then for a' ~ π(s'): `gradient_step` draws them in this order.
        let noise_pi = Tensor::randn([b, act_dim], opts);
        let noise_next = Tensor::randn([b, act_dim], opts);
        let mixture_params = MixtureParams::read(&self.actor);

        // 1. z = f_s(s) with its trace (for the critic loss's backward) and a ~ π(z) (eq. 8–11)
        // | the Bellman target's inputs (eq. 4): a' ~ π(f_s(s')) and x' = [f̄_s(s'), f̄_a(a')].
        let (encoder, obs, params) = (p.encoder.handles(), batch.obs.shallow_clone(), &mixture_params);
        let noise = noise_pi.shallow_clone();
        let state_encoder = self.critic.encoder.handles().expect("no CNN");
        let actor = self.actor.handles();
        let target_encoder = self.critic_target.encoder.handles().expect("no CNN");
        let target_fa = self.critic_target.action_encoder.handles();
        let next_obs = batch.next_obs.shallow_clone();
        let ((z, encoder_trace, mixture, dist, actions_pi, log_prob), (x_next, next_log_prob)) = join(
            move || {
                let (z, trace) = encoder.forward_traced(&obs);
                let mixture = MixtureBatch::forward(params, &z);
                let dist = SquashedGaussian::new(mixture.mean_tensor(), mixture.std_tensor().log());
                let (actions, log_prob) = dist.squash_with_log_prob(&noise);
                (z, trace, mixture, dist, actions, log_prob)
            },
            move || {
                let next_z = state_encoder.forward(&next_obs);
                let (next_actions, next_log_prob) =
                    actor.forward(&next_z).dist().squash_with_log_prob(&noise_next);
                let next_zt = target_encoder.forward(&next_obs);
                let next_fa = target_fa.forward(&next_actions);
                (Tensor::cat(&[next_zt, next_fa], 1), next_log_prob)
            },
        );

        // 2. α, read before its update (see `gradient_step`).
        let ent_coef = self.entropy.value();
        let mean_log_prob = log_prob.mean(Kind::Float).double_value(&[]);
        let ent_coef_loss = self.entropy.update(mean_log_prob);

        // 3. y = r + γ(1 − d)(min_i Q̄_i(x') − α log π(a'|s')), the target critics one on each
        // thread.
        let next_q = p.twins.target_min_q(x_next);
        let target_q =
            soft_target(&batch.rewards, &batch.dones, self.hp.gamma, &next_q, &next_log_prob, ent_coef);

        // 4. Critic loss (eq. 5) on x = [z, f_a(a)]: the twin MLP gives its gradients and
        // ∂L_Q/∂x; its z columns go back through f_s and its f_a(a) columns through f_a (the
        // only gradients the encoders get), with Adam on f_s and f_a on this thread while the
        // other thread runs Adam on the twin MLP's part of the group.
        let latent_dim = z.size()[1];
        let (fa_pre, fa_trace) = p.action_encoder.forward_traced(&batch.actions);
        let fa = fa_pre.relu();
        let x = Tensor::cat(&[&z, &fa], 1);
        let (critic_loss, g_x) = p.twins.critic_step(x, target_q, true);
        let g_x = g_x.expect("input gradient requested");
        let mut parts = self.critic_opt.step_in_ranges(&p.critic_grads.flat, &p.ranges).into_iter();
        let (front, twin_mlp) = (parts.next().expect("two ranges"), parts.next().expect("two ranges"));
        let (encoder, action_encoder) = (p.encoder.handles(), p.action_encoder.handles());
        let encoder_grads: Vec<Dense> = p.encoder_grads.iter().map(Dense::handles).collect();
        let action_encoder_grads: Vec<Dense> = p.action_encoder_grads.iter().map(Dense::handles).collect();
        join(
            move || {
                encoder.backward(&encoder_trace, &g_x.narrow(1, 0, latent_dim), &encoder_grads);
                let g_fa = g_x.narrow(1, latent_dim, g_x.size()[1] - latent_dim);
                let g_pre = fa.threshold_backward(&g_fa, 0.0);
                action_encoder.backward(&fa_trace, &g_pre, Some(&action_encoder_grads), false, false);
                front.run();
            },
            move || twin_mlp.run(),
        );

        // 5. The actor's loss (eq. 16) through the updated critics: the twin MLP gives
        // g = ∂(−mean min_i Q_i)/∂f_a(a_π), f_a turns it into ∂/∂a_π, the squashed Gaussian
        // into ∂/∂μ_z and ∂/∂σ_z (with α log π's), and mixture_grad into the actor's
        // parameters' gradients with L_ent, L_orth and L_τ's.
        let mut stats = UpdateStats {
            critic_loss,
            ent_coef,
            ent_coef_loss,
            entropy: -mean_log_prob,
            ..Default::default()
        };
        if actor_learns {
            let z_new = self.encode(&batch.obs);
            let (fa_pre, fa_trace) = p.action_encoder.forward_traced(&actions_pi);
            let fa_pi = fa_pre.relu();
            let tail = fa_pi.size()[1];
            let (min_q, g_fa) = p.twins.min_q_and_tail_grad(Tensor::cat(&[&z_new, &fa_pi], 1), tail);
            let g_actions = p
                .action_encoder
                .backward(&fa_trace, &fa_pi.threshold_backward(&g_fa, 0.0), None, true, false)
                .expect("input gradient requested");
            // L_π = mean_b(α log π_b − min Q_b): ∂/∂log π_b = α / B.
            let g_log_prob = Tensor::full([b], ent_coef / b as f64, opts);
            let (g_mean, g_log_std) = dist.squash_backward(&noise_pi, &actions_pi, &g_actions, &g_log_prob);
            // σ_z entered as log σ_z: ∂/∂σ_z = ∂/∂log σ_z / σ_z.
            let g_std = g_log_std / mixture.std_tensor();
            let value = (&log_prob.unsqueeze(-1) * ent_coef - &min_q).mean(Kind::Float).double_value(&[]);
            let reg = Regularisers {
                tau: self.proto_hp.reg_gamma,
                orth: self.proto_hp.orth_loss.then_some(self.proto_hp.reg_gamma),
                ent: self.proto_hp.ent_loss.then_some(ent_coef),
            };
            let (grads, values) = mixture.backward(&mixture_params, &g_mean, &g_std, &reg);
            if actor_phase {
                self.actor_opt.step_with_grads(&[grads.prototypes, grads.mu, grads.log_sigma]);
            }
            self.tau_opt.step_with_grads(&[grads.tau_raw]);
            stats.actor_loss = value;
            stats.actor_updated = actor_phase;
            stats.tau_loss = Some(values.tau_loss);
            stats.orth_loss = Some(values.orth_loss);
            stats.ent_loss = Some(values.ent_loss);
        }

        // 6. Targets.
        self.count_update_and_polyak();
        stats
    }
}
