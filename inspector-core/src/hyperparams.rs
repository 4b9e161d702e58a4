//! SAC hyperparameters: SB3 2.9 defaults, per-env defaults from rl-zoo3's `sac.yml` (and the
//! paper's Table 4 where it names them), and zoo-style YAML overrides (`--hyperparams FILE`).
//!
//! Field names are SB3's, so a zoo file's keys map one to one. A zoo file is either keyed by
//! env id (as rl-zoo3's `hyperparams/sac.yml`) or a flat mapping of keys for one env.

use crate::error::{CoreError, Result};
use serde::{Deserialize, Serialize};

/// The entropy coefficient α: learned (`auto`, SB3: log α optimised from `init`) or fixed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "mode", rename_all = "snake_case")]
pub enum EntCoef {
    Auto { init: f64 },
    Fixed { value: f64 },
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SacHyperparams {
    /// Default training length for this env (`n_timesteps` in zoo files).
    pub n_timesteps: usize,
    pub learning_rate: f64,
    pub buffer_size: usize,
    /// Env steps of uniform random actions before learning starts.
    pub learning_starts: usize,
    pub batch_size: usize,
    /// Polyak coefficient of the target critics.
    pub tau: f64,
    pub gamma: f64,
    /// Env steps between training phases.
    pub train_freq: usize,
    /// Gradient steps per training phase.
    pub gradient_steps: usize,
    pub ent_coef: EntCoef,
    /// Target entropy for `auto` α; `None` means SB3's `-dim(A)`.
    pub target_entropy: Option<f64>,
    pub target_update_interval: usize,
    /// Hidden layer sizes of the actor and of each critic (`policy_kwargs.net_arch`).
    pub net_arch: Vec<i64>,
    /// Initial log std of the gSDE noise (`policy_kwargs.log_std_init`).
    pub log_std_init: f64,
    pub use_sde: bool,
    /// gSDE: one std per (feature, action) pair, else per feature (`policy_kwargs.full_std`).
    #[serde(default = "yes")]
    pub full_std: bool,
    pub sde_sample_freq: i64,
    pub use_sde_at_warmup: bool,
}

impl Default for SacHyperparams {
    /// Stable-Baselines3 2.9 `SAC(...)` defaults.
    fn default() -> Self {
        Self {
            n_timesteps: 1_000_000,
            learning_rate: 3e-4,
            buffer_size: 1_000_000,
            learning_starts: 100,
            batch_size: 256,
            tau: 0.005,
            gamma: 0.99,
            train_freq: 1,
            gradient_steps: 1,
            ent_coef: EntCoef::Auto { init: 1.0 },
            target_entropy: None,
            target_update_interval: 1,
            net_arch: vec![256, 256],
            log_std_init: -3.0,
            use_sde: false,
            full_std: true,
            sde_sample_freq: -1,
            use_sde_at_warmup: false,
        }
    }
}

impl SacHyperparams {
    /// Per-env defaults for an algorithm: ProtoSAC takes the paper's Table 4 where it differs
    /// from rl-zoo3 (Pendulum-v1: learning_starts 200; SAC keeps rl-zoo3's 100, the anchor
    /// configuration). Step budgets are rl-zoo3's, shorter than Table 4's on Pendulum,
    /// MountainCar and LunarLander (`--steps paper`); docs/protosac.md lists every difference.
    pub fn for_env_algo(env_id: &str, algo: &str) -> Self {
        let mut hp = Self::for_env(env_id);
        let base = env_id.strip_prefix("gym:").unwrap_or(env_id);
        if algo == "protosac" && base == "Pendulum-v1" {
            hp.learning_starts = 200;
        }
        // Table 4's γ = 0.9999 made every ProtoSAC run collapse at 40–45k steps: within 1e-4
        // per step of discount, a critic error of a few units makes braking before the goal
        // look better than reaching it (docs/protosac.md, "MountainCar"). SAC keeps 0.9999.
        if algo == "protosac" && base == "MountainCarContinuous-v0" {
            hp.gamma = PROTOSAC_MOUNTAIN_CAR_GAMMA;
        }
        hp
    }

    /// Per-env defaults: rl-zoo3 `hyperparams/sac.yml`, SB3 defaults for the rest. A bridged
    /// id (`gym:Pendulum-v1`) takes the defaults of the env it names.
    pub fn for_env(env_id: &str) -> Self {
        let env_id = env_id.strip_prefix("gym:").unwrap_or(env_id);
        let mut hp = Self::default();
        match env_id {
            // zoo: n_timesteps 20000, learning_rate 1e-3.
            "Pendulum-v1" => {
                hp.n_timesteps = 20_000;
                hp.learning_rate = 1e-3;
            }
            // zoo and paper Table 4 (with gSDE).
            "MountainCarContinuous-v0" => {
                hp.n_timesteps = 50_000;
                hp.learning_rate = 3e-4;
                hp.buffer_size = 50_000;
                hp.batch_size = 512;
                hp.ent_coef = EntCoef::Fixed { value: 0.1 };
                hp.train_freq = 32;
                hp.gradient_steps = 32;
                hp.gamma = 0.9999;
                hp.tau = 0.01;
                hp.learning_starts = 0;
                hp.use_sde = true;
                hp.log_std_init = -3.67;
                hp.net_arch = vec![64, 64];
            }
            // Paper Table 4 (the rest are SB3 defaults there too): 1M steps, learning_starts
            // 10k. rl-zoo3 has no InvertedPendulum-v4/v5 entry.
            "InvertedPendulum-v5" => {
                hp.n_timesteps = 1_000_000;
                hp.learning_starts = 10_000;
            }
            // Paper Table 4: lr 7.3e-4, tau 0.01, learning_starts 10k, buffer 1M, batch 256,
            // auto α; rl-zoo3 sac.yml (where the paper is silent): net_arch [400, 300],
            // n_timesteps 5e5. zoo decays the learning rate linearly (`lin_7.3e-4`); this keeps
            // the paper's constant 7.3e-4.
            "LunarLanderContinuous-v3" => {
                hp.n_timesteps = 500_000;
                hp.learning_rate = 7.3e-4;
                hp.tau = 0.01;
                hp.learning_starts = 10_000;
                hp.net_arch = vec![400, 300];
            }
            // Not in the paper: rl-zoo3 sac.yml's `mujoco-defaults` (HalfCheetah/Hopper-v4,
            // same for v5): 1M steps, learning_starts 10k, SB3 defaults otherwise.
            "Hopper-v5" | "HalfCheetah-v5" => {
                hp.n_timesteps = 1_000_000;
                hp.learning_starts = 10_000;
            }
            // Neither the paper's Table 4 nor rl-zoo3's sac.yml has CarRacing: SB3 defaults,
            // except a 100k-transition buffer (frames are stored as bytes: 55 KB a transition,
            // 5.5 GB full; SB3's 1M default would be 55 GB). Frames reach the CNN as the env
            // gives them: no frame skip, stacking or resizing (see docs/gym-bridge.md).
            "CarRacing-v3" => {
                hp.n_timesteps = 1_000_000;
                hp.buffer_size = 100_000;
            }
            // rl-zoo3 sac.yml Humanoid-v4: mujoco-defaults with n_timesteps 2e6.
            "Humanoid-v5" => {
                hp.n_timesteps = 2_000_000;
                hp.learning_starts = 10_000;
            }
            _ => {}
        }
        hp
    }

    /// Applies a zoo-style YAML document for `env_id` on top of `self` (and of `proto`, which
    /// takes the ProtoSAC keys, when given).
    pub fn apply_yaml(
        &mut self,
        text: &str,
        env_id: &str,
        mut proto: Option<&mut ProtoHyperparams>,
    ) -> Result<()> {
        let doc: serde_yaml::Value =
            serde_yaml::from_str(text).map_err(|e| CoreError::Hyperparams(format!("not valid YAML: {e}")))?;
        let map =
            doc.as_mapping().ok_or_else(|| CoreError::Hyperparams("expected a mapping of keys".into()))?;
        // A zoo file keyed by env id, or a flat mapping of hyperparameters.
        let section = match map.get(env_id) {
            Some(v) => v
                .as_mapping()
                .ok_or_else(|| CoreError::Hyperparams(format!("`{env_id}` is not a mapping")))?,
            None => map,
        };
        for (key, value) in section {
            let key =
                key.as_str().ok_or_else(|| CoreError::Hyperparams(format!("non-string key {key:?}")))?;
            if let Some(p) = proto.as_deref_mut() {
                if p.set(key, value)? {
                    continue;
                }
            }
            self.set(key, value)?;
        }
        if let Some(p) = proto {
            p.validate()?;
        }
        self.validate()
    }

    /// Sets one hyperparameter by its SB3/zoo name.
    pub fn set(&mut self, key: &str, value: &serde_yaml::Value) -> Result<()> {
        let bad = |what: &str| CoreError::Hyperparams(format!("`{key}`: expected {what}, got {value:?}"));
        let as_f64 = || yaml_f64(value).ok_or_else(|| bad("a number"));
        let as_usize = || {
            yaml_f64(value)
                .filter(|v| *v >= 0.0 && v.fract() == 0.0)
                .map(|v| v as usize)
                .ok_or_else(|| bad("a non-negative integer"))
        };
        match key {
            "n_timesteps" => self.n_timesteps = as_usize()?,
            "learning_rate" => self.learning_rate = as_f64()?,
            "buffer_size" => self.buffer_size = as_usize()?,
            "learning_starts" => self.learning_starts = as_usize()?,
            "batch_size" => self.batch_size = as_usize()?,
            "tau" => self.tau = as_f64()?,
            "gamma" => self.gamma = as_f64()?,
            "gradient_steps" => self.gradient_steps = as_usize()?,
            "target_update_interval" => self.target_update_interval = as_usize()?,
            "sde_sample_freq" => {
                self.sde_sample_freq = yaml_f64(value).map(|v| v as i64).ok_or_else(|| bad("an integer"))?
            }
            "use_sde" => self.use_sde = value.as_bool().ok_or_else(|| bad("true or false"))?,
            "use_sde_at_warmup" => {
                self.use_sde_at_warmup = value.as_bool().ok_or_else(|| bad("true or false"))?
            }
            // zoo: an int, or [n, "step"]; episodes are not supported.
            "train_freq" => {
                self.train_freq = match value {
                    serde_yaml::Value::Sequence(s) if s.len() == 2 && s[1].as_str() == Some("step") => {
                        yaml_f64(&s[0]).map(|v| v as usize).ok_or_else(|| bad("[n, \"step\"]"))?
                    }
                    _ => as_usize()?,
                }
            }
            "ent_coef" => {
                self.ent_coef = parse_ent_coef(value).ok_or_else(|| bad("auto, auto_X or a number"))?
            }
            "target_entropy" => {
                self.target_entropy = match value.as_str() {
                    Some("auto") => None,
                    _ => Some(as_f64()?),
                }
            }
            "policy" => match value.as_str() {
                Some("MlpPolicy") => {}
                _ => return Err(bad("MlpPolicy")),
            },
            "policy_kwargs" => {
                let text = value.as_str().ok_or_else(|| bad("a string like \"dict(net_arch=[64, 64])\""))?;
                self.apply_policy_kwargs(text)?;
            }
            other => {
                return Err(CoreError::Hyperparams(format!(
                    "unsupported key `{other}` (supported: n_timesteps, policy, learning_rate, buffer_size, \
                     learning_starts, batch_size, tau, gamma, train_freq, gradient_steps, ent_coef, \
                     target_entropy, target_update_interval, use_sde, sde_sample_freq, use_sde_at_warmup, \
                     policy_kwargs)"
                )))
            }
        }
        Ok(())
    }

    /// Parses rl-zoo3's Python-literal `policy_kwargs`, e.g. `dict(log_std_init=-3.67, net_arch=[64, 64])`.
    fn apply_policy_kwargs(&mut self, text: &str) -> Result<()> {
        let err = |m: String| CoreError::Hyperparams(format!("policy_kwargs `{text}`: {m}"));
        let inner = text
            .trim()
            .strip_prefix("dict(")
            .and_then(|t| t.strip_suffix(')'))
            .ok_or_else(|| err("expected dict(...)".into()))?;
        for (k, v) in split_kwargs(inner) {
            match k.as_str() {
                "net_arch" => {
                    let list = v
                        .trim()
                        .strip_prefix('[')
                        .and_then(|t| t.strip_suffix(']'))
                        .ok_or_else(|| err("net_arch must be a list of ints".into()))?;
                    self.net_arch = list
                        .split(',')
                        .filter(|s| !s.trim().is_empty())
                        .map(|s| s.trim().parse::<i64>().map_err(|_| err(format!("bad layer size `{s}`"))))
                        .collect::<Result<_>>()?;
                }
                "full_std" => {
                    self.full_std = match v.trim() {
                        "True" | "true" => true,
                        "False" | "false" => false,
                        _ => return Err(err(format!("bad full_std `{v}`"))),
                    }
                }
                "use_expln" if v.trim() == "False" => {}
                "clip_mean" if v.trim().parse::<f64>() == Ok(2.0) => {}
                "log_std_init" => {
                    self.log_std_init =
                        v.trim().parse().map_err(|_| err(format!("bad log_std_init `{v}`")))?
                }
                other => return Err(err(format!("unsupported policy_kwargs key `{other}`"))),
            }
        }
        Ok(())
    }

    pub fn validate(&self) -> Result<()> {
        let fail = |m: &str| Err(CoreError::Hyperparams(m.into()));
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return fail("learning_rate must be > 0");
        }
        if self.batch_size == 0 || self.buffer_size == 0 {
            return fail("batch_size and buffer_size must be > 0");
        }
        if !(0.0..=1.0).contains(&self.tau) || !(0.0..=1.0).contains(&self.gamma) {
            return fail("tau and gamma must be in [0, 1]");
        }
        if self.train_freq == 0 || self.target_update_interval == 0 {
            return fail("train_freq and target_update_interval must be >= 1");
        }
        if self.net_arch.is_empty() || self.net_arch.iter().any(|&h| h <= 0) {
            return fail("net_arch must list positive layer sizes");
        }
        match self.ent_coef {
            EntCoef::Auto { init } | EntCoef::Fixed { value: init }
                if init.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) =>
            {
                fail("ent_coef must be > 0")
            }
            _ => Ok(()),
        }
    }
}

/// ProtoSAC's own hyperparameters (paper Sections 4–5, Appendix B); everything else is SAC's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProtoHyperparams {
    /// N prototypes (paper: 30; 60 on InvertedPendulum).
    pub n_prototypes: i64,
    /// Hidden sizes of the state encoder f_s (ReLU after each); its last layer maps to
    /// `latent_dim` with no activation.
    pub encoder_arch: Vec<i64>,
    /// H, the dimension of z and of the prototypes. L_orth can only reach 0 when N ≤ H.
    pub latent_dim: i64,
    /// Width of the action encoder f_a (one linear layer, ReLU).
    pub action_latent_dim: i64,
    /// ε of eq. 8 (and of eq. 12).
    pub sim_eps: f64,
    /// τ of a newly chosen prototype is drawn uniformly from [low, high] ("randomly
    /// initialised"; the paper gives no range).
    #[serde(default = "default_tau_init")]
    pub tau_init: [f64; 2],
    /// Critic-only updates before actor updates start (paper: 3000).
    pub warmup_updates: u64,
    /// τ learns during the warm-up (paper, section 4 "Training": "In this phase, the
    /// importance weights τ are updated"); `false` freezes τ with the rest of the actor.
    /// Checkpoints written before the option existed froze it, hence the serde default.
    #[serde(default = "legacy_tau_in_warmup")]
    pub tau_in_warmup: bool,
    /// M: replace prototypes every M episodes (paper: 20; 0 disables).
    pub replace_every_episodes: u64,
    /// q: prototypes with τ below this quantile are replaced (paper: 0.5).
    pub replace_quantile: f64,
    /// γ of eq. 16 for L_orth and L_τ (paper: 1e-4).
    pub reg_gamma: f64,
    pub orth_loss: bool,
    pub ent_loss: bool,
    /// Every K updates project each prototype onto its nearest encoded replay state (0: never).
    pub project_every: u64,
    /// Replay states encoded when choosing, replacing or projecting prototypes and measuring drift.
    pub candidate_pool: usize,
}

impl Default for ProtoHyperparams {
    fn default() -> Self {
        Self {
            n_prototypes: 30,
            encoder_arch: vec![256],
            latent_dim: 32,
            action_latent_dim: 16,
            sim_eps: 1e-4,
            tau_init: default_tau_init(),
            warmup_updates: 3000,
            tau_in_warmup: true,
            replace_every_episodes: 20,
            replace_quantile: 0.5,
            reg_gamma: 1e-4,
            orth_loss: true,
            ent_loss: true,
            project_every: 0,
            candidate_pool: 4096,
        }
    }
}

impl ProtoHyperparams {
    pub fn for_env(env_id: &str) -> Self {
        let mut hp = Self::default();
        if env_id.starts_with("InvertedPendulum") {
            hp.n_prototypes = 60;
        }
        // Measured: with τ ~ U(0.5, 1.5) the weights P stayed nearly uniform on MountainCar
        // (latent distances 1.5–3 give similarities 0.3–0.5), every μ_i learned the same push
        // and the deterministic policy failed (−5.1 ± 1.1 after 50k steps) although the gSDE
        // exploration reached the goal; sharper initial τ let each prototype own a region.
        if env_id == "MountainCarContinuous-v0" {
            hp.tau_init = [5.0, 15.0];
        }
        // Replacement candidates go through the CNN: 512 frames (57 MB) rather than 4096.
        if env_id.strip_prefix("gym:").unwrap_or(env_id) == "CarRacing-v3" {
            hp.candidate_pool = 512;
        }
        hp
    }

    /// Sets one ProtoSAC hyperparameter by name; `Ok(false)` when `key` is not one of them.
    pub fn set(&mut self, key: &str, value: &serde_yaml::Value) -> Result<bool> {
        let bad = |what: &str| CoreError::Hyperparams(format!("`{key}`: expected {what}, got {value:?}"));
        let num = || yaml_f64(value).ok_or_else(|| bad("a number"));
        let int = || {
            yaml_f64(value)
                .filter(|v| *v >= 0.0 && v.fract() == 0.0)
                .ok_or_else(|| bad("a non-negative integer"))
        };
        let flag = || value.as_bool().ok_or_else(|| bad("true or false"));
        match key {
            "n_prototypes" => self.n_prototypes = int()? as i64,
            "latent_dim" => self.latent_dim = int()? as i64,
            "action_latent_dim" => self.action_latent_dim = int()? as i64,
            "sim_eps" => self.sim_eps = num()?,
            "warmup_updates" => self.warmup_updates = int()? as u64,
            "tau_in_warmup" => self.tau_in_warmup = flag()?,
            "replace_every_episodes" => self.replace_every_episodes = int()? as u64,
            "replace_quantile" => self.replace_quantile = num()?,
            "reg_gamma" => self.reg_gamma = num()?,
            "orth_loss" => self.orth_loss = flag()?,
            "ent_loss" => self.ent_loss = flag()?,
            "project_every" => self.project_every = int()? as u64,
            "candidate_pool" => self.candidate_pool = int()? as usize,
            "tau_init" => {
                let seq = value.as_sequence().filter(|s| s.len() == 2).ok_or_else(|| bad("[low, high]"))?;
                let (lo, hi) = (yaml_f64(&seq[0]), yaml_f64(&seq[1]));
                match (lo, hi) {
                    (Some(lo), Some(hi)) if lo >= 0.0 && hi >= lo => self.tau_init = [lo, hi],
                    _ => return Err(bad("[low, high] with 0 <= low <= high")),
                }
            }
            "encoder_arch" => {
                let seq = value.as_sequence().ok_or_else(|| bad("a list of layer sizes"))?;
                self.encoder_arch = seq
                    .iter()
                    .map(|v| {
                        yaml_f64(v)
                            .filter(|x| *x >= 1.0)
                            .map(|x| x as i64)
                            .ok_or_else(|| bad("positive sizes"))
                    })
                    .collect::<Result<_>>()?;
            }
            _ => return Ok(false),
        }
        Ok(true)
    }

    pub fn validate(&self) -> Result<()> {
        let fail = |m: &str| Err(CoreError::Hyperparams(m.into()));
        if self.n_prototypes < 2 {
            return fail("n_prototypes must be at least 2");
        }
        if self.latent_dim < 1 || self.action_latent_dim < 1 {
            return fail("latent_dim and action_latent_dim must be >= 1");
        }
        if !(self.sim_eps > 0.0 && self.sim_eps < 1.0) {
            return fail("sim_eps must be in (0, 1)");
        }
        if !(0.0..=1.0).contains(&self.replace_quantile) {
            return fail("replace_quantile must be in [0, 1]");
        }
        if self.reg_gamma < 0.0 || !self.reg_gamma.is_finite() {
            return fail("reg_gamma must be >= 0");
        }
        if (self.candidate_pool as i64) < self.n_prototypes {
            return fail("candidate_pool must be at least n_prototypes");
        }
        Ok(())
    }
}

fn default_tau_init() -> [f64; 2] {
    [0.5, 1.5]
}

fn legacy_tau_in_warmup() -> bool {
    false
}

fn yes() -> bool {
    true
}

fn yaml_f64(v: &serde_yaml::Value) -> Option<f64> {
    match v {
        serde_yaml::Value::Number(n) => n.as_f64(),
        // zoo files write `!!float 1e-3`, which serde_yaml may hand over as a tagged string.
        serde_yaml::Value::String(s) => s.trim().parse().ok(),
        serde_yaml::Value::Tagged(t) => yaml_f64(&t.value),
        _ => None,
    }
}

fn parse_ent_coef(v: &serde_yaml::Value) -> Option<EntCoef> {
    if let Some(s) = v.as_str() {
        if s == "auto" {
            return Some(EntCoef::Auto { init: 1.0 });
        }
        if let Some(init) = s.strip_prefix("auto_") {
            return init.parse().ok().map(|init| EntCoef::Auto { init });
        }
    }
    yaml_f64(v).map(|value| EntCoef::Fixed { value })
}

/// Splits `a=1, b=[1, 2]` at top-level commas.
fn split_kwargs(s: &str) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let (mut depth, mut start) = (0i32, 0usize);
    let bytes = s.as_bytes();
    for i in 0..=bytes.len() {
        let c = bytes.get(i).copied().unwrap_or(b',');
        match c {
            b'[' | b'(' => depth += 1,
            b']' | b')' => depth -= 1,
            b',' if depth == 0 => {
                let part = s[start..i.min(s.len())].trim();
                if let Some((k, v)) = part.split_once('=') {
                    out.push((k.trim().to_string(), v.trim().to_string()));
                }
                start = i + 1;
            }
            _ => {}
        }
    }
    out
}

/// ProtoSAC's discount on MountainCarContinuous-v0 (Table 4: 0.9999), see [`SacHyperparams::for_env_algo`].
pub const PROTOSAC_MOUNTAIN_CAR_GAMMA: f64 = 0.99;

/// Evaluations in a run of the env's default length: 20 points of a learning curve (paper
/// Figure 2). rl-zoo3's `--eval-freq` is 25k steps for its budgets of 1M and more; for our
/// shorter defaults that would evaluate a 20k-step Pendulum run never, and this gives 1000
/// (Pendulum), 2500 (MountainCar) and, for LunarLander's 500k, zoo's own 25k.
pub const EVALS_PER_DEFAULT_RUN: usize = 20;

/// `train --eval-freq`'s default: the env's `n_timesteps` over [`EVALS_PER_DEFAULT_RUN`].
pub fn default_eval_freq(hp: &SacHyperparams) -> usize {
    (hp.n_timesteps / EVALS_PER_DEFAULT_RUN).max(1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zoo_file_keyed_by_env() {
        let yaml = r#"
MountainCarContinuous-v0:
  n_timesteps: !!float 50000
  policy: 'MlpPolicy'
  learning_rate: !!float 3e-4
  buffer_size: 50000
  batch_size: 512
  ent_coef: 0.1
  train_freq: 32
  gradient_steps: 32
  gamma: 0.9999
  tau: 0.01
  learning_starts: 0
  use_sde: True
  policy_kwargs: "dict(log_std_init=-3.67, net_arch=[64, 64])"
Pendulum-v1:
  n_timesteps: 20000
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-3
"#;
        let mut hp = SacHyperparams::default();
        hp.apply_yaml(yaml, "MountainCarContinuous-v0", None).unwrap();
        assert_eq!(hp, SacHyperparams::for_env("MountainCarContinuous-v0"));
        let mut hp = SacHyperparams::default();
        hp.apply_yaml(yaml, "Pendulum-v1", None).unwrap();
        assert_eq!(hp, SacHyperparams::for_env("Pendulum-v1"));
    }

    #[test]
    fn flat_file_and_errors() {
        let mut hp = SacHyperparams::default();
        hp.apply_yaml("ent_coef: auto_0.5\ntrain_freq: [4, step]\n", "X", None).unwrap();
        assert_eq!(hp.ent_coef, EntCoef::Auto { init: 0.5 });
        assert_eq!(hp.train_freq, 4);
        let err = hp.apply_yaml("frobnicate: 3\n", "X", None).unwrap_err().to_string();
        assert!(err.contains("unsupported key `frobnicate`"), "{err}");
        let err = hp.apply_yaml("batch_size: -3\n", "X", None).unwrap_err().to_string();
        assert!(err.contains("batch_size"), "{err}");
        assert!(hp.apply_yaml("[1, 2", "X", None).is_err());
        let mut proto = ProtoHyperparams::default();
        hp.apply_yaml("n_prototypes: 10\northo_loss: false\n", "X", Some(&mut proto)).unwrap_err();
        hp.apply_yaml("n_prototypes: 10\north_loss: false\nencoder_arch: [64, 64]\n", "X", Some(&mut proto))
            .unwrap();
        assert_eq!(
            (proto.n_prototypes, proto.orth_loss, proto.encoder_arch.clone()),
            (10, false, vec![64, 64])
        );
    }
}
