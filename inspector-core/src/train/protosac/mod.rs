//! The ProtoSAC agent (paper Section 4, Algorithm 1, Appendix B) on SAC's machinery
//! ([`super::sac`]'s squashed Gaussian, entropy coefficient, twin critics and update order): a
//! state encoder f_s shared by actor and critics, the ProtoActor (eq. 8–11) on z = f_s(s),
//! critics Q_i([z, f_a(a)]) (critic.rs), the gradient step (update.rs), prototype management
//! (manage.rs) and checkpoint tensors (state_dict.rs). Why f_s learns from the critic only and
//! the actor sees z detached: docs/protosac.md, "How the encoder is trained".

mod critic;
mod manage;
mod parallel_update;
mod state_dict;
mod update;

use super::agent::{Agent, AgentEvent, PrototypeContext, PrototypeSnapshot, UpdateStats};
use super::entropy::EntropyCoef;
use super::flat_adam::{FlatAdam, FlatParams};
use super::replay_buffer::{Batch, ReplayBuffer};
use crate::checkpoint::{Algo, Architecture, TensorMap};
use crate::envs::BoxSpace;
use crate::error::Result;
use crate::explain::model::Activation;
use crate::hyperparams::{ProtoHyperparams, SacHyperparams};
use crate::policy::cnn::ImageEncoderSpec;
use crate::policy::encoders::StateEncoder;
use crate::policy::gsde::NoiseMatrix;
use crate::policy::proto_actor::{ProtoActor, ProtoOutput};
use critic::ProtoCritic;
use parallel_update::ParallelUpdate;
use tch::nn;
use tch::{Device, Tensor};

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
    /// The two-thread update, where it applies (see [`parallel_update`]).
    parallel: Option<ParallelUpdate>,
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
        let mut agent = Self {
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
            parallel: None,
        };
        agent.set_parallel_update(true);
        Ok(agent)
    }

    /// Whether updates use the two-thread update where it applies (the default) or always the
    /// autograd one (for comparisons: both compute the same step).
    pub fn set_parallel_update(&mut self, on: bool) {
        self.parallel = if on { ParallelUpdate::new(self) } else { None };
    }

    /// Whether updates take the two-thread update (see [`Self::set_parallel_update`]).
    pub fn uses_parallel_update(&self) -> bool {
        self.parallel.is_some()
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
}

/// Step 1 of both updates: z = f_s(s), keeping its graph for the critic loss (eq. 5 trains
/// f_s), and the ProtoActor (eq. 8–11) on z detached, so that no actor loss reaches f_s
/// (docs/protosac.md, "How the encoder is trained").
fn policy_on_latent(encoder: &StateEncoder, actor: &ProtoActor, obs: &Tensor) -> (Tensor, ProtoOutput) {
    let z = encoder.forward(obs);
    let proto = actor.forward(&z.detach());
    (z, proto)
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
        match self.update_parallel(batch) {
            Some(stats) => stats,
            None => self.gradient_step(batch),
        }
    }

    fn updates_on_own_threads(&self) -> bool {
        self.uses_parallel_update()
    }

    fn reset_noise(&mut self) {
        if let Some((_, noise)) = &mut self.sde {
            noise.resample();
        }
    }
    fn resume_state(&self) -> Vec<(String, Tensor)> {
        self.resume_tensors()
    }
    fn load_resume_state(&mut self, t: &TensorMap) -> Result<()> {
        self.load_resume_tensors(t)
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
        self.manage(ctx)
    }

    fn prototype_snapshot(
        &self,
        buffer: &ReplayBuffer,
        action_space: &BoxSpace,
    ) -> Option<PrototypeSnapshot> {
        self.snapshot(buffer, action_space)
    }

    fn state_dict(&self, buffer: Option<&ReplayBuffer>) -> Vec<(String, Tensor)> {
        self.tensors(buffer)
    }

    fn load_state_dict(&mut self, t: &TensorMap) -> Result<()> {
        self.load_tensors(t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hyperparams::{ProtoHyperparams, SacHyperparams};
    use tch::Kind;

    /// The actor's view of the latent is detached: what the actor's losses are made of (the
    /// mixture's mean, std and weights) has no path to f_s's parameters, while z itself does
    /// (the critic loss trains f_s through it). The updates never ask autograd for f_s's
    /// gradient from the actor's loss, so without the detach every parameter would still come
    /// out the same; this checks the graph itself.
    #[test]
    fn the_actor_sees_the_latent_detached() {
        let hp = SacHyperparams { net_arch: vec![16], ..SacHyperparams::default() };
        let proto =
            ProtoHyperparams { n_prototypes: 4, encoder_arch: vec![8], latent_dim: 4, ..Default::default() };
        let agent = ProtoSacAgent::new(3, 1, &hp, &proto, None, Device::Cpu).unwrap();
        let obs = Tensor::randn([5, 3], (Kind::Float, Device::Cpu));
        let (z, out) = policy_on_latent(&agent.critic.encoder, &agent.actor, &obs);
        let actor_side = out.mean.sum(Kind::Float) + out.std.sum(Kind::Float) + out.weights.sum(Kind::Float);
        let encoder = agent.critic.encoder.parameters();
        let from_actor = Tensor::run_backward(&[&actor_side], &encoder, true, false);
        assert!(from_actor.iter().all(|g| !g.defined()), "the actor's outputs reach f_s");
        let actor_params = [agent.actor.prototypes.shallow_clone(), agent.actor.mu.shallow_clone()];
        let to_actor = Tensor::run_backward(&[&actor_side], &actor_params, false, false);
        assert!(to_actor.iter().all(Tensor::defined), "the actor's own parameters get gradients");
        let from_z = Tensor::run_backward(&[z.sum(Kind::Float)], &encoder, false, false);
        assert!(from_z.iter().all(Tensor::defined), "z keeps f_s's graph for the critic loss");
    }
}
