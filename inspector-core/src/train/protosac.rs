//! The ProtoSAC agent (paper Section 4, Algorithm 1, Appendix B) on SAC's machinery: the same
//! squashed Gaussian, entropy coefficient, twin critics, Bellman target and update order as
//! [`super::sac`], with
//! - a state encoder f_s shared by actor and critics, z = f_s(s);
//! - the ProtoActor (eq. 8–11) on z, and critics Q_i([z, f_a(a)]);
//! - critic-only warm-up for `warmup_updates` updates (Korenkevych et al. 2024);
//! - actor loss L = L_π + α L_ent + γ L_orth + γ L_τ (eq. 13–16);
//! - prototypes chosen from encoded replay states (eq. 12) when learning starts and again when
//!   the warm-up ends, replaced every M episodes below the τ q-quantile, optionally projected.
//!
//! How the encoder is trained: only by the critic loss, and the actor sees z detached (as
//! SAC-AE and DrQ do). The paper's warm-up trains f_s through the critic; letting the actor's
//! gradient into f_s as well would let L_π move the very space the prototypes are defined in,
//! so prototypes and states would drift apart at every step; with a detached z the latent
//! space changes only as the value function needs, and the prototypes follow it through their
//! own gradient, replacement and (optionally) projection. Target networks: f_s, f_a and the
//! twin MLP all have Polyak-averaged copies; the Bellman target uses the target f_s.

use super::agent::PrototypeSnapshot;
use super::agent::UpdateStats;
use super::agent::{Agent, AgentEvent, PrototypeChange, PrototypeContext};
use super::bellman::{critic_loss, soft_target};
use super::entropy::EntropyCoef;
use super::flat_adam::{FlatAdam, FlatParams};
use super::prototypes::{below_quantile, select_least_similar};
use super::replay_buffer::{Batch, ReplayBuffer};
use crate::checkpoint::{Algo, Architecture, TensorMap};
use crate::envs::BoxSpace;
use crate::error::{CoreError, Result};
use crate::explain::model::Activation;
use crate::hyperparams::{ProtoHyperparams, SacHyperparams};
use crate::policy::cnn::ImageEncoderSpec;
use crate::policy::critic::TwinCritic;
use crate::policy::encoders::{ActionEncoder, StateEncoder};
use crate::policy::gsde::NoiseMatrix;
use crate::policy::proto_actor::{ProtoActor, ProtoOutput};
use tch::nn;
use tch::{Device, Kind, Tensor};

/// Recordings: a prototype's usage is its mean weight P_i over this many most recent states.
const USAGE_STATES: usize = 1000;

/// The critic side: f_s, f_a and the twin MLP on [z, f_a(a)].
struct ProtoCritic {
    encoder: StateEncoder,
    action_encoder: ActionEncoder,
    q: TwinCritic,
}

impl ProtoCritic {
    fn new(
        path: &nn::Path,
        obs_dim: i64,
        act_dim: i64,
        hp: &SacHyperparams,
        proto_hp: &ProtoHyperparams,
        image: Option<&ImageEncoderSpec>,
    ) -> Self {
        Self {
            encoder: StateEncoder::new(
                &(path / "encoder"),
                obs_dim,
                &proto_hp.encoder_arch,
                proto_hp.latent_dim,
                image,
            ),
            action_encoder: ActionEncoder::new(
                &(path / "action_encoder"),
                act_dim,
                proto_hp.action_latent_dim,
            ),
            q: TwinCritic::new(
                &(path / "q"),
                proto_hp.latent_dim + proto_hp.action_latent_dim,
                &hp.net_arch,
                2,
            ),
        }
    }

    /// Q-values [n, B, 1] for latents z and actions in [-1, 1].
    fn q_values(&self, z: &Tensor, actions: &Tensor) -> Tensor {
        self.q.forward(&Tensor::cat(&[z, &self.action_encoder.forward(actions)], 1))
    }

    /// Every trainable tensor in a fixed order: f_s (its CNN, then its layers), f_a, the twin MLP.
    fn parameters(&self) -> Vec<Tensor> {
        let mut v = self.encoder.parameters();
        v.push(self.action_encoder.layer.weight.shallow_clone());
        v.push(self.action_encoder.layer.bias.shallow_clone());
        v.extend(self.q.parameters().map(|t| t.shallow_clone()));
        v
    }

    fn state_dict(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut out = self.q.state_dict(prefix);
        out.extend(self.action_encoder.state_dict(&format!("{prefix}.action_encoder")));
        out
    }

    fn load_state_dict(&mut self, t: &TensorMap, prefix: &str) -> Result<()> {
        self.q.load_state_dict(t, prefix)?;
        self.action_encoder.load_state_dict(t, &format!("{prefix}.action_encoder"))
    }
}

pub struct ProtoSacAgent {
    pub device: Device,
    pub obs_dim: i64,
    pub act_dim: i64,
    pub hp: SacHyperparams,
    pub proto_hp: ProtoHyperparams,
    _actor_vs: nn::VarStore,
    pub actor: ProtoActor,
    actor_opt: FlatAdam,
    /// τ̃ alone (see `new`).
    tau_opt: FlatAdam,
    _critic_vs: nn::VarStore,
    critic: ProtoCritic,
    critic_opt: FlatAdam,
    _target_vs: nn::VarStore,
    critic_target: ProtoCritic,
    /// The target's parameters as one buffer, in the same order as `critic_opt`'s group.
    target_flat: FlatParams,
    entropy: EntropyCoef,
    /// gSDE's log std [H, A] and noise matrix over the latent z (None without gSDE).
    sde: Option<(Tensor, NoiseMatrix)>,
    pub n_updates: u64,
    /// Source state and step of each prototype (the replay state it was set from).
    pub source_states: Vec<Vec<f32>>,
    pub source_steps: Vec<u64>,
    initialised_at_start: bool,
    initialised_after_warmup: bool,
    last_replacement_episodes: u64,
}

impl ProtoSacAgent {
    pub fn new(
        obs_dim: i64,
        act_dim: i64,
        hp: &SacHyperparams,
        proto_hp: &ProtoHyperparams,
        image: Option<&ImageEncoderSpec>,
        device: Device,
    ) -> Result<Self> {
        hp.validate()?;
        proto_hp.validate()?;
        let actor_vs = nn::VarStore::new(device);
        let actor = ProtoActor::new(
            &actor_vs.root(),
            proto_hp.n_prototypes,
            proto_hp.latent_dim,
            act_dim,
            proto_hp.sim_eps,
        );
        // gSDE over the latent z (see `sample`): log std [H, A] (or [H, 1]) in the actor's store.
        let sde = hp.use_sde.then(|| {
            let cols = if hp.full_std { act_dim } else { 1 };
            let log_std = actor_vs.root().var(
                "sde_log_std",
                &[proto_hp.latent_dim, cols],
                nn::Init::Const(hp.log_std_init),
            );
            (log_std, NoiseMatrix::new(proto_hp.latent_dim, act_dim, device))
        });
        let mut actor_params =
            vec![actor.prototypes.shallow_clone(), actor.mu.shallow_clone(), actor.log_sigma.shallow_clone()];
        if let Some((log_std, _)) = &sde {
            actor_params.push(log_std.shallow_clone());
        }
        let actor_opt = FlatAdam::new(FlatParams::new(actor_params), hp.learning_rate);
        // τ has its own Adam state because it learns during the warm-up while the rest of the
        // actor waits: torch's Adam keeps state per parameter and skips those without a
        // gradient, so the other actor parameters start their bias correction at step 1 when
        // the actor phase begins, as they would under one torch optimiser.
        let tau_opt = FlatAdam::new(FlatParams::new(vec![actor.tau_raw.shallow_clone()]), hp.learning_rate);
        let critic_vs = nn::VarStore::new(device);
        let critic = ProtoCritic::new(&critic_vs.root(), obs_dim, act_dim, hp, proto_hp, image);
        let critic_opt = FlatAdam::new(FlatParams::new(critic.parameters()), hp.learning_rate);
        let mut target_vs = nn::VarStore::new(device);
        let critic_target = ProtoCritic::new(&target_vs.root(), obs_dim, act_dim, hp, proto_hp, image);
        target_vs.freeze();
        // Same struct, same order: the flat buffers line up parameter by parameter.
        let target_flat = FlatParams::new(critic_target.parameters());
        tch::no_grad(|| target_flat.flat.shallow_clone().copy_(&critic_opt.group.flat));
        let n = proto_hp.n_prototypes as usize;
        Ok(Self {
            device,
            obs_dim,
            act_dim,
            hp: hp.clone(),
            proto_hp: proto_hp.clone(),
            _actor_vs: actor_vs,
            actor,
            actor_opt,
            tau_opt,
            _critic_vs: critic_vs,
            critic,
            critic_opt,
            _target_vs: target_vs,
            critic_target,
            target_flat,
            entropy: EntropyCoef::new(hp, act_dim),
            sde,
            n_updates: 0,
            source_states: vec![Vec::new(); n],
            source_steps: vec![0; n],
            initialised_at_start: false,
            initialised_after_warmup: false,
            last_replacement_episodes: 0,
        })
    }

    /// z = f_s(s) without gradients.
    pub fn encode(&self, obs: &Tensor) -> Tensor {
        tch::no_grad(|| self.critic.encoder.forward(obs))
    }

    /// a ~ π with log π for the mixture `out` of latents `z`: u ~ N(μ_z, σ_z) (eq. 11), or with
    /// gSDE u = μ_z + z·E, the noise matrix's perturbation with the (detached) latent z as the
    /// features that drive the noise, as SB3 uses the actor's last features.
    fn sample(&self, out: &ProtoOutput, z: &Tensor) -> (Tensor, Tensor) {
        match &self.sde {
            None => out.dist().rsample_with_log_prob(),
            Some((log_std, noise)) => {
                let std = log_std.exp().expand([-1, self.act_dim], false);
                noise.sample_with_log_prob(&out.mean, z, &std)
            }
        }
    }

    fn actor_phase(&self) -> bool {
        self.n_updates >= self.proto_hp.warmup_updates
    }

    /// A checkpoint written before τ had its own Adam state keeps τ̃'s moments inside
    /// `optimizer.actor` (order: prototypes, τ̃, μ, log σ, gSDE's log std): the same tensors
    /// with those moments moved to `optimizer.tau`, so `--resume` continues the optimiser
    /// exactly. `None` when the file has the current layout (or no optimiser state).
    fn split_legacy_actor_moments(&self, t: &TensorMap) -> Result<Option<TensorMap>> {
        if t.tensors.contains_key("optimizer.tau.exp_avg")
            || !t.tensors.contains_key("optimizer.actor.exp_avg")
        {
            return Ok(None);
        }
        let (nh, n) = (self.actor.prototypes.numel() as i64, self.actor.tau_raw.numel() as i64);
        let old_len = t.get("optimizer.actor.exp_avg")?.numel() as i64;
        if old_len != self.actor_opt.group.numel() + n {
            return Ok(None); // Another model: the regular load says so.
        }
        let tensors = t.tensors.iter().map(|(k, v)| (k.clone(), v.shallow_clone())).collect();
        let mut out = TensorMap { path: t.path.clone(), tensors };
        for key in ["exp_avg", "exp_avg_sq"] {
            let old = t.get(&format!("optimizer.actor.{key}"))?;
            let actor = Tensor::cat(&[old.narrow(0, 0, nh), old.narrow(0, nh + n, old_len - nh - n)], 0);
            out.tensors.insert(format!("optimizer.actor.{key}"), actor);
            out.tensors.insert(format!("optimizer.tau.{key}"), old.narrow(0, nh, n).copy());
        }
        let step = t.get("optimizer.actor.step")?.shallow_clone();
        out.tensors.insert("optimizer.tau.step".into(), step);
        Ok(Some(out))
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
    fn drift(&self, buffer: &ReplayBuffer) -> Option<(Vec<f32>, Vec<f32>)> {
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

impl Agent for ProtoSacAgent {
    fn algo(&self) -> Algo {
        Algo::ProtoSac
    }

    fn act(&self, obs: &Tensor, deterministic: bool) -> Tensor {
        tch::no_grad(|| {
            let z = self.critic.encoder.forward(obs);
            let out = self.actor.forward(&z);
            if deterministic {
                out.mean.tanh()
            } else {
                self.sample(&out, &z).0
            }
        })
    }

    fn update(&mut self, batch: &Batch) -> UpdateStats {
        let actor_phase = self.actor_phase();
        // 1. a ~ π(z) on the detached latent of s (gSDE: a new noise matrix per step, as SB3).
        self.reset_noise();
        let z = self.critic.encoder.forward(&batch.obs);
        let proto = self.actor.forward(&z.detach());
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

        // 5. Actor loss (eq. 13–16) through the updated critics; gradients go to the actor's
        // parameters only (∂Q/∂a flows through f_a and the MLP, no critic weight gradients).
        let mut stats = UpdateStats {
            critic_loss: critic_loss.double_value(&[]),
            ent_coef,
            ent_coef_loss,
            entropy: -mean_log_prob,
            ..Default::default()
        };
        // During the warm-up only τ learns (paper, section 4), from the same objective.
        let tau_phase = actor_phase || self.proto_hp.tau_in_warmup;
        if tau_phase {
            let z_new = self.encode(&batch.obs);
            let min_q_pi = self.critic.q_values(&z_new, &actions_pi).amin(0, false);
            let policy_loss = (log_prob.unsqueeze(-1) * ent_coef - min_q_pi).mean(Kind::Float);
            let ent_loss = ProtoActor::neg_entropy_loss(&proto.weights);
            let orth_loss = self.actor.orth_loss();
            let tau_loss = self.actor.tau_loss();
            let mut loss = &policy_loss + self.proto_hp.reg_gamma * &tau_loss;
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
            stats.actor_loss = policy_loss.double_value(&[]);
            stats.actor_updated = actor_phase;
            stats.tau_loss = Some(tau_loss.double_value(&[]));
            stats.orth_loss = Some(orth_loss.double_value(&[]));
            stats.ent_loss = Some(ent_loss.double_value(&[]));
        }

        // 6. Targets.
        self.n_updates += 1;
        if self.n_updates.is_multiple_of(self.hp.target_update_interval as u64) {
            self.target_flat.polyak_update_from(&self.critic_opt.group, self.hp.tau);
        }
        stats
    }

    fn reset_noise(&mut self) {
        if let Some((_, noise)) = &mut self.sde {
            noise.resample();
        }
    }
    fn n_updates(&self) -> u64 {
        self.n_updates
    }
    fn set_n_updates(&mut self, n: u64) {
        self.n_updates = n;
        // A resumed agent already has its prototypes.
        self.initialised_at_start = true;
        self.initialised_after_warmup = self.actor_phase();
    }
    fn ent_coef(&self) -> f64 {
        self.entropy.value()
    }

    fn architecture(&self) -> Architecture {
        Architecture {
            actor_net_arch: vec![],
            critic_net_arch: self.hp.net_arch.clone(),
            n_critics: 2,
            activation: Activation::Relu,
            encoder: Some(self.critic.encoder.spec()),
            action_encoder: Some(self.critic.action_encoder.spec()),
            n_prototypes: Some(self.proto_hp.n_prototypes),
            latent_dim: Some(self.proto_hp.latent_dim),
            image_encoder: self.critic.encoder.image.as_ref().map(|e| e.spec.clone()),
        }
    }

    fn manage_prototypes(&mut self, ctx: &mut PrototypeContext) -> Vec<AgentEvent> {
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

    fn prototype_snapshot(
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

    fn state_dict(&self, buffer: Option<&ReplayBuffer>) -> Vec<(String, Tensor)> {
        let mut out = self.critic.encoder.state_dict("encoder");
        out.extend(self.actor.state_dict());
        out.extend(self.critic.state_dict("critic"));
        out.extend(self.critic_target.encoder.state_dict("critic_target.encoder"));
        out.extend(self.critic_target.state_dict("critic_target"));
        out.push(("log_ent_coef".into(), Tensor::from_slice(&[self.entropy.value().ln() as f32])));
        if let Some((log_std, _)) = &self.sde {
            out.push(("actor.sde_log_std".into(), log_std.detach().copy()));
        }
        out.extend(self.actor_opt.state_dict("optimizer.actor"));
        out.extend(self.tau_opt.state_dict("optimizer.tau"));
        out.extend(self.critic_opt.state_dict("optimizer.critic"));
        let n = self.proto_hp.n_prototypes;
        let od = self.obs_dim as usize;
        let sources: Vec<f32> = self
            .source_states
            .iter()
            .flat_map(|s| if s.is_empty() { vec![f32::NAN; od] } else { s.clone() })
            .collect();
        out.push(("actor.source_states".into(), Tensor::from_slice(&sources).view([n, self.obs_dim])));
        let steps: Vec<f32> = self.source_steps.iter().map(|&s| s as f32).collect();
        out.push(("actor.source_steps".into(), Tensor::from_slice(&steps)));
        // When the last replacement ran, so that a resumed run replaces on the same schedule
        // (f32 as every tensor here: exact up to 2^24 episodes).
        let last = [self.last_replacement_episodes as f32];
        out.push(("actor.last_replacement_episodes".into(), Tensor::from_slice(&last)));
        // Drift: distance from each prototype to its nearest encoded replay state.
        if let Some((nearest, dist)) = buffer.and_then(|b| self.drift(b)) {
            out.push(("actor.nearest_states".into(), Tensor::from_slice(&nearest).view([n, self.obs_dim])));
            out.push(("actor.drift".into(), Tensor::from_slice(&dist)));
        }
        out
    }

    fn load_state_dict(&mut self, t: &TensorMap) -> Result<()> {
        self.critic.encoder.load_state_dict(t, "encoder")?;
        self.actor.load_state_dict(t)?;
        self.critic.load_state_dict(t, "critic")?;
        self.critic_target.encoder.load_state_dict(t, "critic_target.encoder")?;
        let split = self.split_legacy_actor_moments(t)?;
        let t = split.as_ref().unwrap_or(t);
        self.actor_opt.load_state_dict(t, "optimizer.actor")?;
        self.tau_opt.load_state_dict(t, "optimizer.tau")?;
        self.critic_opt.load_state_dict(t, "optimizer.critic")?;
        self.critic_target.load_state_dict(t, "critic_target")?;
        self.entropy.set_log_alpha(t.get("log_ent_coef")?.double_value(&[0]));
        if let Some((log_std, _)) = &mut self.sde {
            t.copy_into("actor.sde_log_std", log_std)?;
        }
        let sources =
            Vec::<f32>::try_from(t.get("actor.source_states")?.flatten(0, -1)).map_err(CoreError::Torch)?;
        let steps = Vec::<f32>::try_from(t.get("actor.source_steps")?).map_err(CoreError::Torch)?;
        let od = self.obs_dim as usize;
        for (i, chunk) in sources.chunks(od).enumerate().take(self.source_states.len()) {
            self.source_states[i] =
                if chunk.iter().any(|v| v.is_nan()) { Vec::new() } else { chunk.to_vec() };
            self.source_steps[i] = steps.get(i).copied().unwrap_or(0.0) as u64;
        }
        // Files written before it was saved: 0, so the next episode end may replace at once.
        if let Ok(last) = t.get("actor.last_replacement_episodes") {
            self.last_replacement_episodes = last.double_value(&[0]) as u64;
        }
        Ok(())
    }
}
