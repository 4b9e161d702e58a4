//! The SAC agent and one gradient step in Stable-Baselines3 2.9's order (`SAC.train`): α, the
//! soft Bellman target (eq. 4), the critic loss (eq. 5), the actor loss with the updated critics
//! (eq. 6), the Polyak update. Vector observations on the CPU take `parallel_update`'s
//! two-thread update; everything else the autograd update here. Details: the order step by
//! step and image observations in docs/protosac.md, "SAC's update"; what saves time in
//! docs/training-speed.md, "What the autograd update does to save time".

use super::agent::Agent;
use super::bellman::{critic_loss, soft_target};
use super::entropy::EntropyCoef;
use super::flat_adam::{FlatAdam, FlatParams};
use super::replay_buffer::{Batch, ReplayBuffer};
use crate::checkpoint::{Algo, Architecture, TensorMap};
use crate::error::Result;
use crate::explain::model::Activation;
use crate::hyperparams::SacHyperparams;
use crate::policy::actor::SacActor;
use crate::policy::cnn::{features, ImageEncoder, ImageEncoderSpec};
use crate::policy::critic::TwinCritic;
use parallel_update::ParallelUpdate;
use tch::nn;
use tch::{Device, Kind, Tensor};

/// The name of gSDE's current noise matrix ξ in a run's resume sidecar (both algorithms).
pub(crate) const SDE_NOISE: &str = "agent.sde_noise";

mod parallel_update;

pub use super::agent::UpdateStats;

pub struct SacAgent {
    pub device: Device,
    pub obs_dim: i64,
    pub act_dim: i64,
    pub hp: SacHyperparams,
    _actor_vs: nn::VarStore,
    pub actor: SacActor,
    actor_opt: FlatAdam,
    _critic_vs: nn::VarStore,
    pub critic: TwinCritic,
    /// Image observations: the critics' CNN and its target copy.
    pub critic_features: Option<ImageEncoder>,
    pub target_features: Option<ImageEncoder>,
    critic_opt: FlatAdam,
    pub critic_target: TwinCritic,
    /// The target critic's parameters as one buffer (one-op Polyak update).
    target_flat: FlatParams,
    entropy: EntropyCoef,
    pub n_updates: u64,
    /// The two-thread update, where it applies (see [`parallel_update`]).
    parallel: Option<ParallelUpdate>,
}

impl SacAgent {
    /// `image`: the CNN for image observations (see the module doc), `None` for vectors.
    pub fn new(
        obs_dim: i64,
        act_dim: i64,
        hp: &SacHyperparams,
        image: Option<&ImageEncoderSpec>,
        device: Device,
    ) -> Result<Self> {
        hp.validate()?;
        let actor_vs = nn::VarStore::new(device);
        let sde = hp.use_sde.then_some((hp.log_std_init, hp.full_std));
        let actor = SacActor::new(&actor_vs.root(), obs_dim, act_dim, &hp.net_arch, sde, image);
        let actor_opt = FlatAdam::new(FlatParams::new(actor.parameters()), hp.learning_rate);
        let critic_vs = nn::VarStore::new(device);
        let critic_features =
            image.map(|spec| ImageEncoder::new(&(critic_vs.root() / "features_extractor"), spec));
        let critic_in = image.map(|s| s.features_dim as i64).unwrap_or(obs_dim);
        let critic = TwinCritic::new(&critic_vs.root(), critic_in + act_dim, &hp.net_arch, 2);
        let target_features = critic_features.as_ref().map(|e| e.detached_copy());
        // The same order in the critic's and the target's flat buffers (Polyak update).
        let with_features = |c: &TwinCritic, f: &Option<ImageEncoder>| -> Vec<Tensor> {
            let mut v: Vec<Tensor> = c.parameters().map(|t| t.shallow_clone()).collect();
            v.extend(f.as_ref().map(|e| e.parameters()).unwrap_or_default());
            v
        };
        let critic_opt =
            FlatAdam::new(FlatParams::new(with_features(&critic, &critic_features)), hp.learning_rate);
        let critic_target = critic.detached_copy();
        let target_flat = FlatParams::new(with_features(&critic_target, &target_features));
        let entropy = EntropyCoef::new(hp, act_dim);
        let mut agent = Self {
            device,
            obs_dim,
            act_dim,
            hp: hp.clone(),
            _actor_vs: actor_vs,
            actor,
            actor_opt,
            _critic_vs: critic_vs,
            critic,
            critic_features,
            target_features,
            critic_opt,
            critic_target,
            target_flat,
            entropy,
            n_updates: 0,
            parallel: None,
        };
        agent.set_parallel_update(true);
        Ok(agent)
    }

    /// Whether updates use the hand-differentiated two-thread update where it applies (the
    /// default) or always the autograd one (for comparisons: both compute the same step).
    pub fn set_parallel_update(&mut self, on: bool) {
        self.parallel = if on { ParallelUpdate::new(self) } else { None };
    }

    pub fn ent_coef(&self) -> f64 {
        self.entropy.value()
    }

    /// Actions in [-1, 1] for a batch of observations [B, obs_dim] (no gradients).
    pub fn act(&self, obs: &Tensor, deterministic: bool) -> Tensor {
        tch::no_grad(|| {
            if deterministic {
                self.actor.mode(obs)
            } else {
                self.actor.sample_with_log_prob(obs).0
            }
        })
    }

    /// Whether [`Self::update`] takes the two-thread update (see [`Self::set_parallel_update`]).
    pub fn uses_parallel_update(&self) -> bool {
        self.parallel.is_some()
    }

    /// One SAC gradient step on `batch` (see the module doc for the order).
    pub fn update(&mut self, batch: &Batch) -> UpdateStats {
        match self.update_parallel(batch) {
            Some(stats) => stats,
            None => self.update_autograd(batch),
        }
    }

    /// The update through autograd, for every architecture.
    fn update_autograd(&mut self, batch: &Batch) -> UpdateStats {
        // 1. a ~ π(s), log π(a|s) (gSDE: a fresh noise matrix per gradient step, as SB3).
        self.actor.reset_noise();
        let (actions_pi, log_prob) = self.actor.sample_with_log_prob(&batch.obs);
        let log_prob = log_prob.unsqueeze(-1);

        // 2. Entropy coefficient (α read before its update, as SB3).
        let ent_coef = self.ent_coef();
        let mean_log_prob = log_prob.detach().mean(Kind::Float).double_value(&[]);
        let ent_coef_loss = self.entropy.update(mean_log_prob);

        // 3. Soft Bellman target (eq. 4).
        let target_q: Tensor = tch::no_grad(|| {
            let (next_actions, next_log_prob) = self.actor.sample_with_log_prob(&batch.next_obs);
            let next_s = features(self.target_features.as_ref(), &batch.next_obs);
            let next_q = self.critic_target.min_q(&Tensor::cat(&[&next_s, &next_actions], 1));
            soft_target(&batch.rewards, &batch.dones, self.hp.gamma, &next_q, &next_log_prob, ent_coef)
        });

        // 4. Critic loss (eq. 5).
        let s = features(self.critic_features.as_ref(), &batch.obs);
        let q = self.critic.forward(&Tensor::cat(&[&s, &batch.actions], 1));
        let critic_loss = critic_loss(&q, &target_q);
        self.critic_opt.backward_step(&critic_loss);

        // 5. Actor loss (eq. 6) through the updated critics. Gradients go to the actor's
        // parameters only: autograd computes ∂Q/∂a but no critic weight gradients.
        let s = tch::no_grad(|| features(self.critic_features.as_ref(), &batch.obs));
        let min_q_pi = self.critic.min_q(&Tensor::cat(&[&s, &actions_pi], 1));
        let actor_loss = (log_prob * ent_coef - min_q_pi).mean(Kind::Float);
        self.actor_opt.backward_step(&actor_loss);

        // 6. Targets.
        self.n_updates += 1;
        if self.n_updates.is_multiple_of(self.hp.target_update_interval as u64) {
            self.target_flat.polyak_update_from(&self.critic_opt.group, self.hp.tau);
        }

        UpdateStats {
            critic_loss: critic_loss.double_value(&[]),
            actor_loss: actor_loss.double_value(&[]),
            actor_updated: true,
            ent_coef,
            ent_coef_loss,
            entropy: -mean_log_prob,
            ..Default::default()
        }
    }

    pub fn architecture(&self) -> Architecture {
        Architecture {
            actor_net_arch: self.hp.net_arch.clone(),
            critic_net_arch: self.hp.net_arch.clone(),
            n_critics: self.critic.n_critics,
            activation: Activation::Relu,
            encoder: None,
            action_encoder: None,
            n_prototypes: None,
            latent_dim: None,
            image_encoder: self.actor.features.as_ref().map(|e| e.spec.clone()),
        }
    }

    /// Every tensor of the agent under SB3 state_dict names, plus `log_ent_coef`.
    pub fn state_dict(&self) -> Vec<(String, Tensor)> {
        let mut out = self.actor.state_dict();
        out.extend(self.critic.state_dict("critic"));
        out.extend(self.critic_target.state_dict("critic_target"));
        if let (Some(c), Some(t)) = (&self.critic_features, &self.target_features) {
            out.extend(c.state_dict("critic.features_extractor"));
            out.extend(t.state_dict("critic_target.features_extractor"));
        }
        out.extend(self.entropy.state_dict());
        out.extend(self.actor_opt.state_dict("optimizer.actor"));
        out.extend(self.critic_opt.state_dict("optimizer.critic"));
        out
    }

    /// Restores networks, α and the Adam moments from a checkpoint.
    pub fn load_state_dict(&mut self, t: &TensorMap) -> Result<()> {
        self.actor.load_state_dict(t)?;
        self.critic.load_state_dict(t, "critic")?;
        self.critic_target.load_state_dict(t, "critic_target")?;
        if let (Some(c), Some(tf)) = (&mut self.critic_features, &mut self.target_features) {
            c.load_state_dict(t, "critic.features_extractor")?;
            tf.load_state_dict(t, "critic_target.features_extractor")?;
        }
        self.actor_opt.load_state_dict(t, "optimizer.actor")?;
        self.critic_opt.load_state_dict(t, "optimizer.critic")?;
        self.entropy.load_state_dict(t)?;
        Ok(())
    }
}

impl Agent for SacAgent {
    fn algo(&self) -> Algo {
        Algo::Sac
    }
    fn act(&self, obs: &Tensor, deterministic: bool) -> Tensor {
        SacAgent::act(self, obs, deterministic)
    }
    fn update(&mut self, batch: &Batch) -> UpdateStats {
        SacAgent::update(self, batch)
    }
    fn updates_on_own_threads(&self) -> bool {
        self.uses_parallel_update()
    }
    fn n_updates(&self) -> u64 {
        self.n_updates
    }
    fn set_n_updates(&mut self, n: u64) {
        self.n_updates = n;
    }
    fn ent_coef(&self) -> f64 {
        SacAgent::ent_coef(self)
    }
    fn architecture(&self) -> Architecture {
        SacAgent::architecture(self)
    }
    fn reset_noise(&mut self) {
        self.actor.reset_noise();
    }
    /// gSDE's current noise matrix ξ (kept between resamples).
    fn resume_state(&self) -> Vec<(String, Tensor)> {
        self.actor.sde.iter().map(|sde| (SDE_NOISE.to_string(), sde.noise.xi.detach().copy())).collect()
    }
    fn load_resume_state(&mut self, t: &TensorMap) -> Result<()> {
        if let Some(sde) = &mut self.actor.sde {
            t.copy_into(SDE_NOISE, &mut sde.noise.xi)?;
        }
        Ok(())
    }
    fn state_dict(&self, _buffer: Option<&ReplayBuffer>) -> Vec<(String, Tensor)> {
        SacAgent::state_dict(self)
    }
    fn load_state_dict(&mut self, t: &TensorMap) -> Result<()> {
        SacAgent::load_state_dict(self, t)
    }
}
