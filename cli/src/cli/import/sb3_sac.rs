//! An SB3 SAC `MlpPolicy` as our SAC checkpoint: which zips are SAC with vector observations
//! (and, for the others, what they are), the tensors under our names (docs/checkpoint-format.md
//! follows SB3's state_dict names, so most are copied), gSDE's mean clip and `use_expln`, the
//! entropy coefficient, and the hyperparameters from `data`. docs/sb3-import.md is the table.

use super::error::{ImportError, Result};
use super::sb3_zip::{Sb3Zip, SpaceInfo, PYTORCH_VARIABLES};
use inspector_core::checkpoint::{Algo, Architecture, CheckpointConfig, FORMAT_VERSION};
use inspector_core::envs::BoxSpace;
use inspector_core::explain::model::{Activation, SDE_CLIP_MEAN};
use inspector_core::hyperparams::{EntCoef, SacHyperparams};
use serde_json::{Map, Value};
use std::collections::BTreeSet;
use tch::Tensor;

/// The module of SB3's SAC policies (`MlpPolicy`, `CnnPolicy`, `MultiInputPolicy`).
const SAC_POLICIES: &str = "stable_baselines3.sac.policies";
/// SB3's `clip_mean` default; our gSDE forward clips at [`SDE_CLIP_MEAN`], the same.
const SB3_CLIP_MEAN_DEFAULT: f64 = 2.0;
/// SB3's `log_std_init` default for SAC.
const SB3_LOG_STD_INIT_DEFAULT: f64 = -3.0;
/// SB3's gSDE epsilon, which `expln` adds to the positive log stds (distributions.py).
const SB3_SDE_EPSILON: f64 = 1e-6;

/// A converted model: the checkpoint's config and tensors, and what the user should know.
pub struct Imported {
    pub config: CheckpointConfig,
    pub tensors: Vec<(String, Tensor)>,
    /// Facts about the conversion worth a line each (a value SB3 did not store, a
    /// reparameterisation), also written to `import.json`.
    pub notes: Vec<String>,
}

/// Converts `zip` for env `env_id`, whose spaces the zip's must equal.
pub fn convert(zip: &Sb3Zip, env_id: &str, env_obs: &BoxSpace, env_act: &BoxSpace) -> Result<Imported> {
    let unsupported = |what: String| ImportError::Unsupported { path: zip.path.clone(), what };
    let data = &zip.data;
    check_algorithm(zip).map_err(unsupported)?;
    let policy_kwargs = data.get("policy_kwargs").and_then(Value::as_object).cloned().unwrap_or_default();
    check_policy(zip, &policy_kwargs).map_err(unsupported)?;
    let (obs_space, act_space) = spaces(zip, env_id, env_obs, env_act)?;
    let (od, ad) = (obs_space.dim() as i64, act_space.dim() as i64);

    let mut t = Tensors { zip, used: BTreeSet::new() };
    let mut out: Vec<(String, Tensor)> = Vec::new();
    let mut notes = Vec::new();

    // The actor's MLP: Linear layers at even indices of latent_pi (create_mlp's
    // Linear, ReLU, Linear, ReLU, …).
    let mut actor_arch = Vec::new();
    let mut n_in = od;
    while let Some(w) = t.peek(&format!("actor.latent_pi.{}.weight", 2 * actor_arch.len())) {
        let name = format!("actor.latent_pi.{}", 2 * actor_arch.len());
        let h = w.size().first().copied().unwrap_or(0);
        out.extend(t.linear(&name, &name, h, n_in)?);
        actor_arch.push(h);
        n_in = h;
    }
    if let Some(arch) = kwargs_net_arch(&policy_kwargs, "pi") {
        if arch != actor_arch {
            return Err(unsupported(format!(
                "policy_kwargs.net_arch gives the actor {arch:?}, its tensors have {actor_arch:?}"
            )));
        }
    }
    let use_sde = data.get("use_sde").and_then(Value::as_bool).unwrap_or(false);
    let mut full_std = true;
    if use_sde {
        let clip_mean =
            policy_kwargs.get("clip_mean").and_then(Value::as_f64).unwrap_or(SB3_CLIP_MEAN_DEFAULT);
        if clip_mean != f64::from(SDE_CLIP_MEAN) {
            return Err(unsupported(format!(
                "gSDE with clip_mean {clip_mean}: our gSDE actor clips the mean to ±{SDE_CLIP_MEAN} (SB3's default)"
            )));
        }
        // With clip_mean > 0 SB3 wraps mu in Sequential(Linear, Hardtanh): `actor.mu.0.*`.
        out.extend(t.linear("actor.mu.0", "actor.mu", ad, n_in)?);
        let log_std = t.take("actor.log_std")?;
        let cols = log_std.size().get(1).copied().unwrap_or(0);
        if log_std.size().len() != 2 || log_std.size()[0] != n_in || (cols != ad && cols != 1) {
            return Err(t.shape_error("actor.log_std", &log_std, &format!("[{n_in}, {ad}] or [{n_in}, 1]")));
        }
        full_std = cols == ad;
        let use_expln = policy_kwargs.get("use_expln").and_then(Value::as_bool).unwrap_or(false);
        let log_std = if use_expln {
            notes.push(
                "gSDE with use_expln: actor.log_std holds log(expln(log_std)), so that its exp is SB3's std"
                    .into(),
            );
            expln_as_log(&log_std)
        } else {
            log_std
        };
        out.push(("actor.log_std".into(), log_std));
    } else {
        out.extend(t.linear("actor.mu", "actor.mu", ad, n_in)?);
        out.extend(t.linear("actor.log_std", "actor.log_std", ad, n_in)?);
    }

    // The critics: qf{i} Linear layers on [obs, action], the last with one output.
    let mut n_critics = 0;
    let mut critic_arch: Option<Vec<i64>> = None;
    while t.peek(&format!("critic.qf{n_critics}.0.weight")).is_some() {
        let mut hidden = Vec::new();
        let mut n_in = od + ad;
        loop {
            let name = format!("critic.qf{n_critics}.{}", 2 * hidden.len());
            let Some(w) = t.peek(&format!("{name}.weight")) else {
                return Err(unsupported(format!("critic qf{n_critics} ends without a 1-output layer")));
            };
            let h = w.size().first().copied().unwrap_or(0);
            for prefix in ["critic", "critic_target"] {
                let name = name.replacen("critic", prefix, 1);
                out.extend(t.linear(&name, &name, h, n_in)?);
            }
            if h == 1 && t.peek(&format!("critic.qf{n_critics}.{}.weight", 2 * hidden.len() + 2)).is_none() {
                break;
            }
            hidden.push(h);
            n_in = h;
        }
        match &critic_arch {
            Some(a) if *a != hidden => {
                return Err(unsupported(format!("critics of different sizes: {a:?} and {hidden:?}")))
            }
            _ => critic_arch = Some(hidden),
        }
        n_critics += 1;
    }
    let Some(critic_arch) = critic_arch else {
        return Err(unsupported("no critic tensors (critic.qf0.*) in policy.pth".into()));
    };
    if let Some(arch) = kwargs_net_arch(&policy_kwargs, "qf") {
        if arch != critic_arch {
            return Err(unsupported(format!(
                "policy_kwargs.net_arch gives the critics {arch:?}, their tensors have {critic_arch:?}"
            )));
        }
    }

    // α: learned (`log_ent_coef`) or fixed (`ent_coef_tensor`, α itself).
    let log_ent_coef = if let Some(l) = t.peek(&format!("{PYTORCH_VARIABLES}log_ent_coef")) {
        let l = l.shallow_clone();
        t.used.insert(format!("{PYTORCH_VARIABLES}log_ent_coef"));
        l
    } else if let Some(a) = t.peek(&format!("{PYTORCH_VARIABLES}ent_coef_tensor")) {
        let a = a.shallow_clone();
        t.used.insert(format!("{PYTORCH_VARIABLES}ent_coef_tensor"));
        a.log()
    } else {
        return Err(unsupported(
            "pytorch_variables.pth has neither `log_ent_coef` nor `ent_coef_tensor` (SB3's SAC saves one)"
                .into(),
        ));
    };
    if log_ent_coef.numel() != 1 {
        return Err(t.shape_error("log_ent_coef", &log_ent_coef, "[1]"));
    }
    let log_ent_coef = log_ent_coef.reshape([1]);
    let ent_coef = log_ent_coef.double_value(&[0]).exp();
    out.push(("log_ent_coef".into(), log_ent_coef));

    let leftover: Vec<&String> =
        zip.tensors.keys().filter(|k| !k.starts_with(PYTORCH_VARIABLES) && !t.used.contains(*k)).collect();
    if !leftover.is_empty() {
        return Err(unsupported(format!(
            "policy.pth has tensors an SB3 SAC MlpPolicy does not: {}",
            leftover.iter().map(|s| s.as_str()).collect::<Vec<_>>().join(", ")
        )));
    }

    let hyperparams = hyperparams(zip, &policy_kwargs, &actor_arch, use_sde, full_std, ad, &mut notes);
    let number = |key: &str| data.get(key).and_then(Value::as_u64);
    let seed = number("seed").unwrap_or_else(|| {
        notes.push("the zip has no seed (SAC(seed=None)): config.seed is 0".into());
        0
    });
    let config = CheckpointConfig {
        format_version: FORMAT_VERSION,
        algo: Algo::Sac,
        env_id: env_id.to_string(),
        observation_space: obs_space,
        action_space: act_space,
        architecture: Architecture {
            actor_net_arch: actor_arch,
            critic_net_arch: critic_arch,
            n_critics,
            activation: Activation::Relu,
            encoder: None,
            action_encoder: None,
            n_prototypes: None,
            latent_dim: None,
            image_encoder: None,
        },
        hyperparams,
        step: number("num_timesteps").unwrap_or(0),
        updates: number("_n_updates").unwrap_or(0),
        episodes: number("_episode_num").unwrap_or(0),
        seed,
        ent_coef,
        created_by: format!(
            "protosac {} import --sb3 (stable-baselines3 {})",
            env!("CARGO_PKG_VERSION"),
            zip.sb3_version.as_deref().unwrap_or("unknown")
        ),
        sim_eps: None,
        protosac: None,
        distill: None,
        observation_normalization: "none".into(),
        evaluation: None,
        train_seconds: None,
        train_cpu: None,
    };
    config
        .check()
        .map_err(|m| ImportError::EnvMismatch { env: env_id.to_string(), message: format!("config: {m}") })?;
    Ok(Imported { config, tensors: out, notes })
}

/// SAC only: names the algorithm of any other zip from its policy class's module (SB3 stores
/// no algorithm name) and the fields only that algorithm saves.
fn check_algorithm(zip: &Sb3Zip) -> std::result::Result<(), String> {
    let module = zip
        .data
        .get("policy_class")
        .and_then(|p| p.get("__module__"))
        .and_then(Value::as_str)
        .ok_or_else(|| "`data` names no policy class module (policy_class.__module__)".to_string())?;
    if module == SAC_POLICIES {
        return Ok(());
    }
    let has = |key: &str| zip.data.contains_key(key);
    let name = match module {
        "stable_baselines3.common.policies" if has("clip_range") => "PPO".to_string(),
        "stable_baselines3.common.policies" => "A2C".to_string(),
        "stable_baselines3.td3.policies"
            if zip.data.get("policy_delay").and_then(Value::as_u64) == Some(1)
                && zip.data.get("target_policy_noise").and_then(Value::as_f64) == Some(0.0) =>
        {
            "DDPG".to_string()
        }
        "stable_baselines3.td3.policies" => "TD3".to_string(),
        "stable_baselines3.dqn.policies" => "DQN".to_string(),
        m => match m.strip_prefix("sb3_contrib.").and_then(|r| r.split('.').next()) {
            Some(algo) => format!("sb3-contrib {}", algo.to_uppercase()),
            None => format!("an unknown algorithm's (policy class from `{m}`)"),
        },
    };
    Err(format!("a {name} model (policy class from `{module}`); only SB3 SAC zips can be imported"))
}

/// `MlpPolicy` with vector observations and a Box action space, ReLU, no features extractor
/// with parameters.
fn check_policy(zip: &Sb3Zip, policy_kwargs: &Map<String, Value>) -> std::result::Result<(), String> {
    let obs = &zip.observation_space;
    if obs.kind == "Dict" {
        return Err(
            "MultiInputPolicy (a Dict observation space); only MlpPolicy with vector observations".into()
        );
    }
    if zip.tensors.keys().any(|k| k.starts_with("actor.features_extractor.")) {
        return Err(format!(
            "CnnPolicy (or a features extractor with parameters, observations {:?}); only MlpPolicy with vector \
             observations",
            obs.shape
        ));
    }
    if let Some(fe) = policy_kwargs.get("features_extractor_class") {
        let fe = fe.as_str().unwrap_or("a custom class");
        if !fe.contains("FlattenExtractor") {
            return Err(format!("features_extractor_class {fe}; only SB3's FlattenExtractor (MlpPolicy)"));
        }
    }
    if obs.kind != "Box" || obs.shape.len() != 1 {
        return Err(format!(
            "a {} observation space of shape {:?}; only MlpPolicy with vector (1-D Box) observations",
            obs.kind, obs.shape
        ));
    }
    let act = &zip.action_space;
    if act.kind != "Box" || act.shape.len() != 1 {
        return Err(format!("a {} action space of shape {:?}; SAC acts in a 1-D Box", act.kind, act.shape));
    }
    if let Some(a) = policy_kwargs.get("activation_fn") {
        let a = a.as_str().unwrap_or("a custom activation");
        if !a.contains("torch.nn.modules.activation.ReLU'") {
            return Err(format!(
                "activation_fn {a}; our SAC checkpoints apply ReLU (architecture.activation)"
            ));
        }
    }
    Ok(())
}

/// The zip's spaces as `BoxSpace`s, after checking them against the env's: sizes first (the
/// message the issue asks for), then every bound, as SB3's own `load(env=…)` refuses spaces
/// that differ.
fn spaces(
    zip: &Sb3Zip,
    env_id: &str,
    env_obs: &BoxSpace,
    env_act: &BoxSpace,
) -> Result<(BoxSpace, BoxSpace)> {
    let mismatch = |message: String| ImportError::EnvMismatch { env: env_id.to_string(), message };
    let as_box = |what: &str, s: &SpaceInfo| -> Result<BoxSpace> {
        match (&s.low, &s.high) {
            (Some(l), Some(h)) if l.len() == h.len() => Ok(BoxSpace::new(l.clone(), h.clone())),
            _ => {
                Err(ImportError::Zip { path: zip.path.clone(), message: format!("the {what} has no bounds") })
            }
        }
    };
    let (obs, act) =
        (as_box("observation space", &zip.observation_space)?, as_box("action space", &zip.action_space)?);
    if (obs.dim(), act.dim()) != (env_obs.dim(), env_act.dim()) {
        return Err(mismatch(format!(
            "the env has {} observation and {} action values, the SB3 model {} and {}",
            env_obs.dim(),
            env_act.dim(),
            obs.dim(),
            act.dim()
        )));
    }
    for (what, ours, theirs) in [("observation", env_obs, &obs), ("action", env_act, &act)] {
        if ours != theirs {
            return Err(mismatch(format!(
                "the env's {what} bounds are {:?}..{:?}, the SB3 model's {:?}..{:?}",
                ours.low, ours.high, theirs.low, theirs.high
            )));
        }
    }
    Ok((obs, act))
}

/// `policy_kwargs.net_arch` for the actor (`pi`) or the critics (`qf`): a list for both, or
/// a dict with `pi` and `qf`.
fn kwargs_net_arch(policy_kwargs: &Map<String, Value>, part: &str) -> Option<Vec<i64>> {
    let arch = policy_kwargs.get("net_arch")?;
    let list = if arch.is_array() { arch } else { arch.get(part)? };
    list.as_array()?.iter().map(Value::as_i64).collect()
}

/// log(expln(x)), SB3's expln: exp(x) for x ≤ 0, log1p(x + ε) + 1 above (distributions.py),
/// so that exp() of the stored tensor, which our gSDE std takes, is SB3's std.
fn expln_as_log(log_std: &Tensor) -> Tensor {
    let positive = log_std.gt(0.0);
    let above = (log_std.clamp_min(0.0) + SB3_SDE_EPSILON).log1p() + 1.0;
    log_std.where_self(&positive.logical_not(), &above.log())
}

/// SB3's training settings under our names; a setting SB3 did not store readably keeps our
/// default, with a note.
fn hyperparams(
    zip: &Sb3Zip,
    policy_kwargs: &Map<String, Value>,
    actor_arch: &[i64],
    use_sde: bool,
    full_std: bool,
    act_dim: i64,
    notes: &mut Vec<String>,
) -> SacHyperparams {
    let d = SacHyperparams::default();
    let data = &zip.data;
    let mut unread = Vec::new();
    let mut usize_of = |key: &str, default: usize| match data.get(key).and_then(Value::as_u64) {
        Some(v) => v as usize,
        None => {
            unread.push(key.to_string());
            default
        }
    };
    let n_timesteps = usize_of("_total_timesteps", d.n_timesteps);
    let buffer_size = usize_of("buffer_size", d.buffer_size);
    let learning_starts = usize_of("learning_starts", d.learning_starts);
    let batch_size = usize_of("batch_size", d.batch_size);
    let target_update_interval = usize_of("target_update_interval", d.target_update_interval);
    let float =
        |key: &str, default: f64, unread: &mut Vec<String>| match data.get(key).and_then(Value::as_f64) {
            Some(v) => v,
            None => {
                unread.push(key.to_string());
                default
            }
        };
    let learning_rate = float("learning_rate", d.learning_rate, &mut unread);
    let tau = float("tau", d.tau, &mut unread);
    let gamma = float("gamma", d.gamma, &mut unread);
    let train_freq = match &zip.train_freq {
        Some(tf) => {
            if tf.unit != "step" {
                notes.push(format!(
                    "train_freq is {} {}s; stored as {} (our train_freq counts steps)",
                    tf.frequency, tf.unit, tf.frequency
                ));
            }
            tf.frequency.max(1) as usize
        }
        None => {
            unread.push("train_freq (stable_baselines3 is not importable in the venv to unpickle it)".into());
            d.train_freq
        }
    };
    let gradient_steps = match data.get("gradient_steps").and_then(Value::as_i64) {
        Some(g) if g >= 1 => g as usize,
        Some(g) => {
            notes.push(format!(
                "gradient_steps {g} (as many as env steps): stored as train_freq, {train_freq}"
            ));
            train_freq
        }
        None => {
            unread.push("gradient_steps".into());
            d.gradient_steps
        }
    };
    let ent_coef = match data.get("ent_coef") {
        Some(Value::Number(n)) => EntCoef::Fixed { value: n.as_f64().unwrap_or(0.0) },
        Some(Value::String(s)) if s == "auto" => EntCoef::Auto { init: 1.0 },
        Some(Value::String(s)) => match s.strip_prefix("auto_").and_then(|v| v.parse::<f64>().ok()) {
            Some(init) => EntCoef::Auto { init },
            None => {
                unread.push(format!("ent_coef ({s:?})"));
                d.ent_coef.clone()
            }
        },
        _ => {
            unread.push("ent_coef".into());
            d.ent_coef.clone()
        }
    };
    // null means −dim(A) in our schema, which is also what SB3's "auto" resolves to.
    let target_entropy =
        data.get("target_entropy").and_then(Value::as_f64).filter(|&v| v != -(act_dim as f64));
    let sde_sample_freq = data.get("sde_sample_freq").and_then(Value::as_i64).unwrap_or(d.sde_sample_freq);
    let use_sde_at_warmup = data.get("use_sde_at_warmup").and_then(Value::as_bool).unwrap_or(false);
    let log_std_init =
        policy_kwargs.get("log_std_init").and_then(Value::as_f64).unwrap_or(SB3_LOG_STD_INIT_DEFAULT);
    if !unread.is_empty() {
        notes.push(format!("not readable in the zip, so our defaults: {}", unread.join(", ")));
    }
    SacHyperparams {
        n_timesteps,
        learning_rate,
        buffer_size,
        learning_starts,
        batch_size,
        tau,
        gamma,
        train_freq,
        gradient_steps,
        ent_coef,
        target_entropy,
        target_update_interval,
        net_arch: actor_arch.to_vec(),
        log_std_init,
        use_sde,
        full_std,
        sde_sample_freq,
        use_sde_at_warmup,
    }
}

/// The zip's tensors, with the names a conversion has taken (the rest must be none).
struct Tensors<'a> {
    zip: &'a Sb3Zip,
    used: BTreeSet<String>,
}

impl Tensors<'_> {
    fn peek(&self, name: &str) -> Option<&Tensor> {
        self.zip.tensors.get(name)
    }

    fn take(&mut self, name: &str) -> Result<Tensor> {
        let t = self.peek(name).ok_or_else(|| ImportError::Unsupported {
            path: self.zip.path.clone(),
            what: format!("policy.pth has no `{name}`, which an SB3 SAC MlpPolicy has"),
        })?;
        let t = t.shallow_clone();
        self.used.insert(name.to_string());
        Ok(t)
    }

    fn shape_error(&self, name: &str, t: &Tensor, expected: &str) -> ImportError {
        ImportError::Unsupported {
            path: self.zip.path.clone(),
            what: format!("`{name}` is {:?}, expected {expected}", t.size()),
        }
    }

    /// A Linear layer `from.{weight,bias}` `[n_out, n_in]`, `[n_out]`, under the name `to`.
    fn linear(&mut self, from: &str, to: &str, n_out: i64, n_in: i64) -> Result<Vec<(String, Tensor)>> {
        let (w, b) = (self.take(&format!("{from}.weight"))?, self.take(&format!("{from}.bias"))?);
        if w.size() != [n_out, n_in] {
            return Err(self.shape_error(&format!("{from}.weight"), &w, &format!("[{n_out}, {n_in}]")));
        }
        if b.size() != [n_out] {
            return Err(self.shape_error(&format!("{from}.bias"), &b, &format!("[{n_out}]")));
        }
        Ok(vec![(format!("{to}.weight"), w), (format!("{to}.bias"), b)])
    }
}
