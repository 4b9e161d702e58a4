//! The one override path for every hyperparameter struct: a zoo YAML file's keys and
//! `--hp KEY=VALUE` (VALUE read as YAML, so `[64, 64]`, `true`, `1e-3` and `!!float 5e4` read as
//! in a zoo file) set a field by its serde name, through the struct's own `Deserialize`, so the
//! struct's types are the only parser. SB3's spellings that are not plain field values
//! (`policy`, `policy_kwargs`, `train_freq: [n, step]`, `ent_coef: auto_X`,
//! `target_entropy: auto`) are translated into fields by [`SacHyperparams::set`].

use super::{EntCoef, ProtoHyperparams, SacHyperparams};
use crate::error::{ExplainError, Result};
use serde::de::DeserializeOwned;
use serde::Serialize;
use serde_norway::Value as Yaml;

fn error(message: String) -> ExplainError {
    ExplainError::Hyperparams(message)
}

/// `KEY=VALUE` → the key and its YAML value.
pub fn parse_override(text: &str) -> Result<(String, Yaml)> {
    let (k, v) = text.split_once('=').ok_or_else(|| error(format!("--hp `{text}`: expected KEY=VALUE")))?;
    let value = serde_norway::from_str(v).map_err(|e| error(format!("--hp `{text}`: {e}")))?;
    Ok((k.trim().to_string(), value))
}

/// The serde field names of `target` (a struct serialising to a map).
pub fn field_names<T: Serialize>(target: &T) -> Vec<String> {
    match serde_json::to_value(target) {
        Ok(serde_json::Value::Object(map)) => map.keys().cloned().collect(),
        _ => Vec::new(),
    }
}

/// Sets field `key` of `target` to `value` through `T`'s `Deserialize`; `Ok(false)` when `T` has
/// no such field, an error naming the key when the value does not fit it.
pub fn set_field<T: Serialize + DeserializeOwned>(target: &mut T, key: &str, value: &Yaml) -> Result<bool> {
    let mut doc = serde_json::to_value(&*target).map_err(|e| error(e.to_string()))?;
    let Some(map) = doc.as_object_mut() else { return Ok(false) };
    if !map.contains_key(key) {
        return Ok(false);
    }
    map.insert(key.to_string(), to_json(value).map_err(|m| error(format!("`{key}`: {m}")))?);
    *target = serde_json::from_value(doc).map_err(|e| error(format!("`{key}`: {e} (got {value:?})")))?;
    Ok(true)
}

/// A YAML value as JSON: whole floats become integers (a zoo file writes `!!float 50000` for a
/// step count), and a tagged scalar is read through its tag.
fn to_json(v: &Yaml) -> std::result::Result<serde_json::Value, String> {
    use serde_json::Value as J;
    Ok(match v {
        Yaml::Null => J::Null,
        Yaml::Bool(b) => J::Bool(*b),
        Yaml::Number(n) => {
            if let Some(i) = n.as_i64() {
                J::from(i)
            } else if let Some(u) = n.as_u64() {
                J::from(u)
            } else {
                number(n.as_f64().unwrap_or(f64::NAN))?
            }
        }
        Yaml::String(s) => J::String(s.clone()),
        Yaml::Sequence(items) => J::Array(items.iter().map(to_json).collect::<std::result::Result<_, _>>()?),
        Yaml::Mapping(m) => {
            let mut out = serde_json::Map::new();
            for (k, v) in m {
                let k = k.as_str().ok_or_else(|| format!("non-string key {k:?}"))?;
                out.insert(k.to_string(), to_json(v)?);
            }
            J::Object(out)
        }
        Yaml::Tagged(t) => match &t.value {
            Yaml::String(s) => number(s.trim().parse().map_err(|_| format!("`{s}` is not a number"))?)?,
            inner => to_json(inner)?,
        },
    })
}

fn number(x: f64) -> std::result::Result<serde_json::Value, String> {
    if !x.is_finite() {
        return Err(format!("{x} is not a finite number"));
    }
    Ok(if x.fract() == 0.0 && x.abs() < 9.0e15 {
        serde_json::Value::from(x as i64)
    } else {
        serde_json::Value::from(x)
    })
}

/// Sets `key` on ProtoSAC's hyperparameters when it is one of theirs, else on SAC's.
pub fn set_key(
    hp: &mut SacHyperparams,
    proto: Option<&mut ProtoHyperparams>,
    key: &str,
    value: &Yaml,
) -> Result<()> {
    if let Some(p) = proto {
        if p.set(key, value)? {
            return Ok(());
        }
    }
    hp.set(key, value)
}

/// Applies `--hp KEY=VALUE` overrides in order (ProtoSAC keys go to `proto`), then validates.
pub fn apply_overrides(
    hp: &mut SacHyperparams,
    proto: &mut ProtoHyperparams,
    overrides: &[String],
) -> Result<()> {
    for o in overrides {
        let (k, v) = parse_override(o)?;
        set_key(hp, Some(proto), &k, &v)?;
    }
    hp.validate()?;
    proto.validate()
}

impl SacHyperparams {
    /// Applies a zoo-style YAML document for `env_id` on top of `self` (and of `proto`, which
    /// takes the ProtoSAC keys, when given). A zoo file is either keyed by env id (as rl-zoo3's
    /// `hyperparams/sac.yml`) or a flat mapping of keys for one env.
    pub fn apply_yaml(
        &mut self,
        text: &str,
        env_id: &str,
        mut proto: Option<&mut ProtoHyperparams>,
    ) -> Result<()> {
        let doc: Yaml = serde_norway::from_str(text).map_err(|e| error(format!("not valid YAML: {e}")))?;
        let map = doc.as_mapping().ok_or_else(|| error("expected a mapping of keys".into()))?;
        let section = match map.get(env_id) {
            Some(v) => v.as_mapping().ok_or_else(|| error(format!("`{env_id}` is not a mapping")))?,
            None => map,
        };
        for (key, value) in section {
            let key = key.as_str().ok_or_else(|| error(format!("non-string key {key:?}")))?;
            set_key(self, proto.as_deref_mut(), key, value)?;
        }
        if let Some(p) = proto {
            p.validate()?;
        }
        self.validate()
    }

    /// Sets one hyperparameter by its SB3/zoo name.
    pub fn set(&mut self, key: &str, value: &Yaml) -> Result<()> {
        let bad = |what: &str| error(format!("`{key}`: expected {what}, got {value:?}"));
        let translated = match key {
            "policy" => {
                return match value.as_str() {
                    Some("MlpPolicy") => Ok(()),
                    _ => Err(bad("MlpPolicy")),
                }
            }
            "policy_kwargs" => {
                let text = value.as_str().ok_or_else(|| bad("a string like \"dict(net_arch=[64, 64])\""))?;
                return self.apply_policy_kwargs(text);
            }
            // zoo: an int, or [n, "step"]; episodes are not supported.
            "train_freq" => match value {
                Yaml::Sequence(s) if s.len() == 2 && s[1].as_str() == Some("step") => s[0].clone(),
                Yaml::Sequence(_) => return Err(bad("n or [n, \"step\"]")),
                other => other.clone(),
            },
            "ent_coef" => {
                let coef = match value.as_str() {
                    Some("auto") => EntCoef::Auto { init: 1.0 },
                    Some(s) => match s.strip_prefix("auto_").map(str::parse) {
                        Some(Ok(init)) => EntCoef::Auto { init },
                        _ => return Err(bad("auto, auto_X or a number")),
                    },
                    None => match to_json(value).ok().and_then(|j| j.as_f64()) {
                        Some(value) => EntCoef::Fixed { value },
                        None => return Err(bad("auto, auto_X or a number")),
                    },
                };
                self.ent_coef = coef;
                return Ok(());
            }
            "target_entropy" if value.as_str() == Some("auto") => Yaml::Null,
            _ => value.clone(),
        };
        if set_field(self, key, &translated)? {
            return Ok(());
        }
        let mut supported = field_names(self);
        supported.extend(["policy".to_string(), "policy_kwargs".to_string()]);
        supported.sort();
        Err(error(format!("unsupported key `{key}` (supported: {})", supported.join(", "))))
    }

    /// Parses rl-zoo3's Python-literal `policy_kwargs`, e.g.
    /// `dict(log_std_init=-3.67, net_arch=[64, 64])`.
    fn apply_policy_kwargs(&mut self, text: &str) -> Result<()> {
        let err = |m: String| error(format!("policy_kwargs `{text}`: {m}"));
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
}

impl ProtoHyperparams {
    /// Sets one ProtoSAC hyperparameter by name; `Ok(false)` when `key` is not one of them.
    pub fn set(&mut self, key: &str, value: &Yaml) -> Result<bool> {
        set_field(self, key, value)
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hyperparams::EntCoef;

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
