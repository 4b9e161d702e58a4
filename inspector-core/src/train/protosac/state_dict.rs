//! ProtoSAC's checkpoint tensors: what [`crate::train::Agent::state_dict`] writes (networks,
//! α, gSDE's log std, the three optimisers, prototype sources and drift) and reads back,
//! including the actor optimiser of files written before τ had its own Adam state.

use super::ProtoSacAgent;
use crate::checkpoint::TensorMap;
use crate::error::{CoreError, Result};
use crate::train::replay_buffer::ReplayBuffer;
use tch::Tensor;

impl ProtoSacAgent {
    pub(super) fn tensors(&self, buffer: Option<&ReplayBuffer>) -> Vec<(String, Tensor)> {
        let mut out = self.critic.encoder.state_dict("encoder");
        out.extend(self.actor.state_dict());
        out.extend(self.critic.state_dict("critic"));
        out.extend(self.critic_target.encoder.state_dict("critic_target.encoder"));
        out.extend(self.critic_target.state_dict("critic_target"));
        out.extend(self.entropy.state_dict());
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

    pub(super) fn load_tensors(&mut self, t: &TensorMap) -> Result<()> {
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
        self.entropy.load_state_dict(t)?;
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

    /// What the sidecar of an exact resume adds (trainer/run_state.rs): gSDE's noise matrix
    /// and whether each initialisation has run (a run stopped before its first one must
    /// still make it; `set_n_updates` alone assumes it has).
    pub(super) fn resume_tensors(&self) -> Vec<(String, Tensor)> {
        let flags = [self.initialised_at_start as u8 as f32, self.initialised_after_warmup as u8 as f32];
        let mut out = vec![("agent.prototypes_initialised".to_string(), Tensor::from_slice(&flags))];
        if let Some((_, noise)) = &self.sde {
            out.push((crate::train::sac::SDE_NOISE.into(), noise.xi.detach().copy()));
        }
        out
    }

    pub(super) fn load_resume_tensors(&mut self, t: &TensorMap) -> Result<()> {
        let flags = Vec::<f32>::try_from(t.get("agent.prototypes_initialised")?).map_err(CoreError::Torch)?;
        if let [start, warmup] = flags[..] {
            (self.initialised_at_start, self.initialised_after_warmup) = (start == 1.0, warmup == 1.0);
        }
        if let Some((_, noise)) = &mut self.sde {
            t.copy_into(crate::train::sac::SDE_NOISE, &mut noise.xi)?;
        }
        Ok(())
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
}
