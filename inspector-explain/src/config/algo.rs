//! [`Algo`]: what trained a checkpoint (`config.algo`), by its name in files and on the
//! command line.

use serde::{Deserialize, Serialize};

/// What trained a checkpoint, and so which networks its tensors hold.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Algo {
    /// Soft Actor-Critic with SB3's MLP policy (the anchor).
    Sac,
    /// ProtoSAC: the prototype actor of eq. 8, 10–11 trained with SAC.
    #[serde(rename = "protosac")]
    ProtoSac,
    /// Shared-PW-Net distilled from a SAC teacher, with the paper's linear head (eq. 9).
    SharedPwNet,
    /// A distilled student with ProtoSAC's mixture head instead (ours, not the paper's baseline).
    MixtureImitation,
}

impl Algo {
    pub const ALL: [Algo; 4] = [Algo::Sac, Algo::ProtoSac, Algo::SharedPwNet, Algo::MixtureImitation];

    /// The name in checkpoints and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            Algo::Sac => "sac",
            Algo::ProtoSac => "protosac",
            Algo::SharedPwNet => "shared_pw_net",
            Algo::MixtureImitation => "mixture_imitation",
        }
    }

    /// The actor decides by similarity to prototypes (every algorithm but SAC).
    pub fn has_prototypes(self) -> bool {
        self != Algo::Sac
    }

    /// Distilled from a teacher rather than trained by RL.
    pub fn is_distilled(self) -> bool {
        matches!(self, Algo::SharedPwNet | Algo::MixtureImitation)
    }
}

impl std::fmt::Display for Algo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Algo {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Algo::ALL.into_iter().find(|a| a.as_str() == s).ok_or_else(|| {
            let known: Vec<&str> = Algo::ALL.iter().map(|a| a.as_str()).collect();
            format!("unknown algo `{s}` (known: {})", known.join(", "))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn algo_names_round_trip_in_json_and_on_the_command_line() {
        for a in Algo::ALL {
            let json = serde_json::to_string(&a).unwrap();
            assert_eq!(json, format!("\"{}\"", a.as_str()));
            assert_eq!(serde_json::from_str::<Algo>(&json).unwrap(), a);
            assert_eq!(a.as_str().parse::<Algo>().unwrap(), a);
        }
        assert!("ppo".parse::<Algo>().unwrap_err().contains("known: sac, protosac"));
    }
}
