//! What each observation and action dimension means to a person: names and units from the
//! environments' documentation, representative states (presets), and angles an observation
//! holds as (cos, sin). The one table of it; the server's model summary carries it, so the
//! dashboard and any other client show the same names. Unknown ids (anything the Gymnasium
//! bridge runs) get generic names `s[i]` and `a[i]`.

use serde::Serialize;

/// One observation or action dimension.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Dim {
    pub name: String,
    /// SI-style unit, empty where the quantity has none (or the docs give none).
    pub unit: String,
}

/// A named observation worth starting from.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Preset {
    pub name: String,
    pub observation: Vec<f32>,
}

/// An angle θ stored in the observation as cos θ and sin θ (Pendulum-v1), so a client can offer
/// one angle control instead of two coupled ones.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Angle {
    pub name: String,
    /// Index of cos θ in the observation.
    pub cos: usize,
    /// Index of sin θ in the observation.
    pub sin: usize,
    /// Index of the angle's rate of change, when the observation has it.
    pub rate: Option<usize>,
    /// What θ = 0 is, and which way θ grows.
    pub convention: String,
}

/// Everything [`describe`] knows about an environment's spaces.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EnvMetadata {
    /// One entry per observation value; empty for image observations (a frame's pixels have no
    /// names, and tens of thousands of `s[i]` would only bloat every summary).
    pub observation: Vec<Dim>,
    /// One entry per action dimension.
    pub action: Vec<Dim>,
    pub presets: Vec<Preset>,
    /// Where an explorer starts; null: the middle of the observation bounds.
    pub default_observation: Option<Vec<f32>>,
    pub angle: Option<Angle>,
    /// True when the names come from the environment's documentation, false for generic ones.
    pub documented: bool,
}

struct Known {
    id: &'static str,
    /// Empty: image observations.
    observation: &'static [(&'static str, &'static str)],
    action: &'static [(&'static str, &'static str)],
    presets: &'static [(&'static str, &'static [f32])],
    default_observation: Option<&'static [f32]>,
    angle: Option<(&'static str, usize, usize, Option<usize>, &'static str)>,
}

/// Names and units as Gymnasium 1.4.0's documentation gives them.
const KNOWN: &[Known] = &[
    Known {
        id: "Pendulum-v1",
        observation: &[("cos θ", ""), ("sin θ", ""), ("θ̇", "rad/s")],
        action: &[("torque", "N·m")],
        presets: &[
            ("upright", &[1.0, 0.0, 0.0]),
            ("hanging", &[-1.0, 0.0, 0.0]),
            ("horizontal (left)", &[0.0, 1.0, 0.0]),
            ("swinging", &[-1.0, 0.0, 4.0]),
        ],
        // Hanging down at rest.
        default_observation: Some(&[-1.0, 0.0, 0.0]),
        angle: Some(("θ", 0, 1, Some(2), "0° = upright, + counter-clockwise")),
    },
    Known {
        id: "MountainCarContinuous-v0",
        observation: &[("position x", ""), ("velocity ẋ", "")],
        action: &[("force", "")],
        presets: &[],
        default_observation: None,
        angle: None,
    },
    Known {
        id: "CarRacing-v3",
        observation: &[],
        action: &[("steering", ""), ("gas", ""), ("brake", "")],
        presets: &[],
        default_observation: None,
        angle: None,
    },
];

fn dims(table: &[(&str, &str)]) -> Vec<Dim> {
    table.iter().map(|(n, u)| Dim { name: n.to_string(), unit: u.to_string() }).collect()
}

fn generic(prefix: &str, n: usize) -> Vec<Dim> {
    (0..n).map(|i| Dim { name: format!("{prefix}[{i}]"), unit: String::new() }).collect()
}

/// The metadata of `env_id` (a `gym:` prefix is ignored) for a model with these dimensions.
/// `image` says the observation is a frame. A known id whose table does not fit the dimensions
/// (another version of the env) falls back to generic names rather than mislabel a value.
pub fn describe(env_id: &str, obs_dim: usize, act_dim: usize, image: bool) -> EnvMetadata {
    let id = env_id.strip_prefix("gym:").unwrap_or(env_id);
    let known = KNOWN.iter().find(|k| k.id == id).filter(|k| {
        let obs_fits = if image { k.observation.is_empty() } else { k.observation.len() == obs_dim };
        obs_fits && k.action.len() == act_dim
    });
    let Some(k) = known else {
        return EnvMetadata {
            observation: if image { Vec::new() } else { generic("s", obs_dim) },
            action: generic("a", act_dim),
            presets: Vec::new(),
            default_observation: None,
            angle: None,
            documented: false,
        };
    };
    EnvMetadata {
        observation: dims(k.observation),
        action: dims(k.action),
        presets: k
            .presets
            .iter()
            .map(|(name, obs)| Preset { name: name.to_string(), observation: obs.to_vec() })
            .collect(),
        default_observation: k.default_observation.map(<[f32]>::to_vec),
        angle: k.angle.map(|(name, cos, sin, rate, convention)| Angle {
            name: name.into(),
            cos,
            sin,
            rate,
            convention: convention.into(),
        }),
        documented: true,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pendulum_has_names_units_presets_and_its_angle() {
        let m = describe("Pendulum-v1", 3, 1, false);
        assert!(m.documented);
        let names: Vec<&str> = m.observation.iter().map(|d| d.name.as_str()).collect();
        assert_eq!(names, ["cos θ", "sin θ", "θ̇"]);
        assert_eq!(m.observation[2].unit, "rad/s");
        assert_eq!(m.action[0], Dim { name: "torque".into(), unit: "N·m".into() });
        assert_eq!(m.presets.len(), 4);
        assert!(m.presets.iter().all(|p| p.observation.len() == 3));
        assert_eq!(m.default_observation.as_deref(), Some(&[-1.0, 0.0, 0.0][..]));
        let a = m.angle.expect("an angle");
        assert_eq!((a.cos, a.sin, a.rate), (0, 1, Some(2)));
        assert_eq!(describe("gym:Pendulum-v1", 3, 1, false), describe("Pendulum-v1", 3, 1, false));
    }

    #[test]
    fn unknown_or_mismatched_envs_get_generic_names() {
        let m = describe("Hopper-v5", 11, 3, false);
        assert!(!m.documented);
        assert_eq!(m.observation.len(), 11);
        assert_eq!(m.observation[10].name, "s[10]");
        assert_eq!(m.action[2].name, "a[2]");
        assert!(m.presets.is_empty() && m.angle.is_none() && m.default_observation.is_none());
        // A Pendulum table does not label a 4-value observation.
        let m = describe("Pendulum-v1", 4, 1, false);
        assert!(!m.documented && m.angle.is_none());
        assert_eq!(m.observation[0].name, "s[0]");
    }

    #[test]
    fn image_observations_have_no_per_value_names() {
        let m = describe("CarRacing-v3", 96 * 96 * 3, 3, true);
        assert!(m.documented && m.observation.is_empty());
        assert_eq!(m.action[1].name, "gas");
        let m = describe("SomeAtari-v0", 84 * 84, 2, true);
        assert!(!m.documented && m.observation.is_empty() && m.action.len() == 2);
        // A vector observation under CarRacing's id is not mislabelled as a frame.
        assert!(!describe("CarRacing-v3", 5, 3, false).documented);
    }
}
