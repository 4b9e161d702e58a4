//! SAC's hyperparameters under SB3's names: SB3 2.9 defaults and per-env defaults from
//! rl-zoo3's `sac.yml` (and the paper's Table 4 where it names them; docs/protosac.md lists
//! every difference).

use super::PROTOSAC_MOUNTAIN_CAR_GAMMA;
use crate::config::algo::Algo;
use crate::error::{ExplainError, Result};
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
    #[serde(default = "full_std_default")]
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
    pub fn for_env_algo(env_id: &str, algo: Algo) -> Self {
        let mut hp = Self::for_env(env_id);
        let base = env_id.strip_prefix("gym:").unwrap_or(env_id);
        if algo == Algo::ProtoSac && base == "Pendulum-v1" {
            hp.learning_starts = 200;
        }
        // Table 4's γ = 0.9999 made every ProtoSAC run collapse at 40–45k steps: within 1e-4
        // per step of discount, a critic error of a few units makes braking before the goal
        // look better than reaching it (docs/protosac.md, "MountainCar"). SAC keeps 0.9999.
        if algo == Algo::ProtoSac && base == "MountainCarContinuous-v0" {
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

    pub fn validate(&self) -> Result<()> {
        let fail = |m: &str| Err(ExplainError::Hyperparams(m.into()));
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

/// Files written before `full_std` was recorded used SB3's default, full std.
fn full_std_default() -> bool {
    true
}
