//! The paper's published numbers, for the column beside ours. Source: "This State Looks Like
//! That: Self-Interpretable Reinforcement Learning Agents Using Prototype Soft Actor-Critic"
//! (ProtoSAC), Table 2 (mean ± std return over 30 simulations), Table 3 (fidelity: mean squared
//! deviation ± std without the most active prototype), Section 5 "Sensitivity Analysis" on
//! Figure 5 (prototypes sufficient to keep the full model's return) and Table 4 (training
//! timesteps). Env names are mapped to the Gymnasium ids the paper's setup names.

use crate::config::Algo;
use crate::fidelity::MeanStd;
use serde::{Deserialize, Serialize};

/// Where the values come from, as shown in the reports.
pub const SOURCE: &str = "ProtoSAC paper (\"This State Looks Like That\"), Tables 2–5 and Figure 5";

const fn ms(mean: f64, std: f64) -> MeanStd {
    MeanStd { mean, std }
}

/// Table 2: (env id, SAC, Shared-PW-Net, ProtoSAC).
pub const TABLE2: [(&str, MeanStd, MeanStd, MeanStd); 8] = [
    ("Pendulum-v1", ms(-141.79, 61.79), ms(-524.33, 386.99), ms(-152.24, 83.50)),
    ("LunarLanderContinuous-v3", ms(256.59, 88.26), ms(258.77, 55.17), ms(282.42, 19.90)),
    ("MountainCarContinuous-v0", ms(97.55, 0.27), ms(97.63, 0.30), ms(95.29, 0.77)),
    ("InvertedPendulum-v5", ms(1000.0, 0.0), ms(33.43, 10.37), ms(1000.0, 0.0)),
    ("Hopper-v5", ms(3380.251, 1.980), ms(3374.412, 3.049), ms(3386.222, 8.855)),
    ("HalfCheetah-v5", ms(11098.333, 150.083), ms(10369.168, 1248.026), ms(9875.183, 77.872)),
    ("Humanoid-v5", ms(4574.069, 1358.091), ms(496.586, 133.035), ms(4953.814, 3.268)),
    ("CarRacing-v3", ms(232.968, 143.422), ms(-32.528, 9.124), ms(369.047, 189.355)),
];

/// Table 3: (env id, Shared-PW-Net, ProtoSAC).
pub const TABLE3: [(&str, MeanStd, MeanStd); 4] = [
    ("Hopper-v5", ms(0.182, 0.174), ms(0.534, 0.354)),
    ("HalfCheetah-v5", ms(0.402, 0.282), ms(0.696, 0.528)),
    ("Humanoid-v5", ms(0.050, 0.044), ms(0.084, 0.021)),
    ("CarRacing-v3", ms(0.188, 0.064), ms(0.383, 0.525)),
];

/// Section 5, Sensitivity Analysis (Figure 5): "in the simple task of Pendulum, 5 prototypes are
/// sufficient to retain the performances of the full model, whereas in more complex tasks such
/// as LunarLander, the amount ... raises to 10" (MountainCar is plotted without a number).
pub const FIGURE5_SUFFICIENT: [(&str, usize); 2] = [("Pendulum-v1", 5), ("LunarLanderContinuous-v3", 10)];

/// Table 4: training timesteps.
pub const TABLE4_TIMESTEPS: [(&str, usize); 4] = [
    ("MountainCarContinuous-v0", 400_000),
    ("Pendulum-v1", 1_000_000),
    ("InvertedPendulum-v5", 1_000_000),
    ("LunarLanderContinuous-v3", 1_000_000),
];

/// Table 5: average training time in minutes, (env id, SAC, ProtoSAC), on "an Intel(R)
/// Xeon(R) CPU E5-2698 v4 @ 2.20GHz and a Tesla V100-SXM2-32GB" (Appendix).
pub const TABLE5_MINUTES: [(&str, f64, f64); 4] = [
    ("Pendulum-v1", 314.0, 490.0),
    ("LunarLanderContinuous-v3", 378.0, 540.0),
    ("MountainCarContinuous-v0", 157.0, 204.0),
    ("InvertedPendulum-v5", 314.0, 426.0),
];

/// The machine behind Table 5.
pub const TABLE5_MACHINE: &str = "Intel(R) Xeon(R) CPU E5-2698 v4 @ 2.20GHz + Tesla V100-SXM2-32GB";

/// Table 5's (SAC, ProtoSAC) minutes for `env`.
pub fn training_minutes(env: &str) -> Option<(f64, f64)> {
    TABLE5_MINUTES.iter().find(|r| r.0 == env).map(|r| (r.1, r.2))
}

/// What the paper reports for one env.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PaperEnv {
    pub env: String,
    /// Table 2 return, mean ± std over 30 simulations.
    pub return_sac: Option<MeanStd>,
    pub return_shared_pw_net: Option<MeanStd>,
    pub return_protosac: Option<MeanStd>,
    /// Table 3 fidelity.
    pub fidelity_shared_pw_net: Option<MeanStd>,
    pub fidelity_protosac: Option<MeanStd>,
    /// Prototypes sufficient for the full return (Figure 5, Section 5).
    pub prototypes_sufficient: Option<usize>,
    /// Table 4 training timesteps.
    pub timesteps: Option<usize>,
    pub source: String,
}

impl PaperEnv {
    /// The paper's return for one of our algos (`sac`, `protosac`, `shared_pw_net`).
    pub fn return_of(&self, algo: Algo) -> Option<MeanStd> {
        match algo {
            Algo::Sac => self.return_sac,
            Algo::ProtoSac => self.return_protosac,
            Algo::SharedPwNet => self.return_shared_pw_net,
            Algo::MixtureImitation => None,
        }
    }
    pub fn fidelity_of(&self, algo: Algo) -> Option<MeanStd> {
        match algo {
            Algo::ProtoSac => self.fidelity_protosac,
            Algo::SharedPwNet => self.fidelity_shared_pw_net,
            Algo::Sac | Algo::MixtureImitation => None,
        }
    }
}

/// The paper's values for `env`, or `None` when the paper has none.
pub fn for_env(env: &str) -> Option<PaperEnv> {
    let t2 = TABLE2.iter().find(|r| r.0 == env);
    let t3 = TABLE3.iter().find(|r| r.0 == env);
    let f5 = FIGURE5_SUFFICIENT.iter().find(|r| r.0 == env).map(|r| r.1);
    let t4 = timesteps(env);
    if t2.is_none() && t3.is_none() && f5.is_none() && t4.is_none() {
        return None;
    }
    Some(PaperEnv {
        env: env.into(),
        return_sac: t2.map(|r| r.1),
        return_shared_pw_net: t2.map(|r| r.2),
        return_protosac: t2.map(|r| r.3),
        fidelity_shared_pw_net: t3.map(|r| r.1),
        fidelity_protosac: t3.map(|r| r.2),
        prototypes_sufficient: f5,
        timesteps: t4,
        source: SOURCE.into(),
    })
}

/// Table 4's training timesteps for `env`.
pub fn timesteps(env: &str) -> Option<usize> {
    TABLE4_TIMESTEPS.iter().find(|r| r.0 == env).map(|r| r.1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pendulum_has_returns_and_the_figure5_count_but_no_fidelity() {
        let p = for_env("Pendulum-v1").unwrap();
        assert_eq!(p.return_of(Algo::Sac), Some(ms(-141.79, 61.79)));
        assert_eq!(p.return_of(Algo::ProtoSac), Some(ms(-152.24, 83.50)));
        assert_eq!(p.fidelity_of(Algo::ProtoSac), None);
        assert_eq!(p.prototypes_sufficient, Some(5));
        assert_eq!(p.timesteps, Some(1_000_000));
        assert_eq!(for_env("Hopper-v5").unwrap().fidelity_of(Algo::ProtoSac), Some(ms(0.534, 0.354)));
        // `protosac distill` checkpoints (algo `shared_pw_net`) sit beside the paper's Shared-PW-Net.
        assert_eq!(p.return_of(Algo::SharedPwNet), Some(ms(-524.33, 386.99)));
        assert_eq!(for_env("Hopper-v5").unwrap().fidelity_of(Algo::SharedPwNet), Some(ms(0.182, 0.174)));
        assert!(for_env("Acrobot-v1").is_none());
    }
}
