//! A loaded model for inference without libtorch: the checkpoint's interpretable tensors
//! (prototype models) or its actor (SAC) as plain f32 arrays, and a forward pass over them.
//! [`dense`]: layers and MLPs; [`sac`]: the SAC actor; [`proto`]: f_s, eq. 8 and the
//! prediction layers. This file: the loader and the [`Policy`] implementations.
//!
//! Why not tch: for one state, tch's dispatch and autograd bookkeeping cost several times the
//! arithmetic (~85k multiply-adds on Pendulum), and a process that links libtorch starts
//! hundreds of MB larger (figures: docs/server.md, "Why a second binary"). The explanation
//! server and the reports run on this; a test keeps it equal to the tch model to 1e-5.

pub mod dense;
pub mod proto;
pub mod sac;

pub use dense::{dot, Activation, Dense, Mlp, LAYERNORM_EPS};
pub use proto::{Distribution, Head, HeadOutput, ProtoNet, SdeLogStd, Similarities};
pub use sac::{SacNet, SacOutput, SDE_CLIP_MEAN};

use crate::cnn::{Cnn, ImageEncoderSpec};
use crate::config::{Algo, CheckpointConfig};
use crate::error::{ExplainError, Result};
use crate::evaluate::Policy;
use crate::model_file::ModelFile;
use inspector_envs::BoxSpace;
use std::path::{Path, PathBuf};

/// What a model is, from its checkpoint config.
#[derive(Clone, Debug)]
pub struct ModelInfo {
    pub path: PathBuf,
    pub algo: Algo,
    pub env_id: String,
    pub observation_space: BoxSpace,
    pub action_space: BoxSpace,
    pub step: u64,
    pub seed: u64,
    /// `best.safetensors` of a run: the evaluation that made it the best model.
    pub evaluation: Option<crate::evaluate::Evaluation>,
    /// Training wall time to this checkpoint, evaluations left out, and the CPU it ran on.
    pub train_seconds: Option<f64>,
    pub train_cpu: Option<String>,
}

/// Why a `shared_pw_net` file with τ, μ, σ and no `actor.prediction.weight` is refused (the
/// tch loader says the same).
pub const LEGACY_SHARED_PW_NET: &str = "a `shared_pw_net` checkpoint with a mixture head (τ, μ, σ) from an \
     older `protosac distill`: distil it again (eq. 9's `actor.prediction.weight`), or set its \
     config's algo to `mixture_imitation`";

/// What kind of network a model is.
#[derive(Clone, Debug)]
pub enum Net {
    Sac(SacNet),
    Proto(ProtoNet),
}

/// A checkpoint loaded for inference.
#[derive(Clone, Debug)]
pub struct Model {
    pub info: ModelInfo,
    /// The checkpoint's whole config, as written.
    pub config: serde_json::Value,
    pub net: Net,
}

impl Model {
    /// Loads the tensors inference needs from a SAC or ProtoSAC checkpoint.
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| ExplainError::io(path, e))?;
        Self::from_bytes(path, &bytes)
    }

    /// [`Model::load`] of a file already read (the server reads with its own limits).
    pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<Self> {
        let needed = |name: &str| {
            name.starts_with("actor.latent_pi.")
                || name.starts_with("actor.features_extractor.")
                || name.starts_with("actor.mu")
                || name.starts_with("actor.log_std")
                || name.starts_with("encoder.")
                || matches!(
                    name,
                    "actor.prototypes"
                        | "actor.prediction.weight"
                        | "actor.sde_log_std"
                        | "actor.tau"
                        | "actor.sigma"
                        | "actor.source_states"
                        | "actor.source_steps"
                        | "actor.drift"
                        | "actor.nearest_states"
                )
        };
        let file = ModelFile::parse(path, bytes, needed)?;
        Self::from_file(file)
    }

    pub fn from_file(mut file: ModelFile) -> Result<Self> {
        let path = file.path.clone();
        let bad = |m: String| ExplainError::checkpoint(&path, m);
        let cfg: CheckpointConfig =
            serde_json::from_value(file.config.clone()).map_err(|e| bad(format!("config: {e}")))?;
        cfg.check().map_err(|m| bad(format!("config: {m}")))?;
        check_tensors_finite(&file).map_err(bad)?;
        if cfg.observation_normalization != "none" {
            return Err(bad(format!(
                "unsupported observation_normalization `{}`",
                cfg.observation_normalization
            )));
        }
        let (od, ad) = (cfg.observation_space.dim(), cfg.action_space.dim());
        if od == 0 || ad == 0 {
            return Err(bad("observation and action spaces must have at least one dimension".into()));
        }
        let image = cfg.architecture.image_encoder.as_ref();
        if let Some(spec) = image {
            if spec.obs_dim() != od {
                return Err(bad(format!(
                    "architecture.image_encoder is {}×{}×{} = {} values, the observations have {od}",
                    spec.height,
                    spec.width,
                    spec.channels,
                    spec.obs_dim()
                )));
            }
        }
        // The MLPs start from the CNN's features for image observations.
        let mlp_in = image.map(|s| s.features_dim).unwrap_or(od);
        let use_sde = cfg.hyperparams.use_sde;
        let net = match cfg.algo {
            Algo::Sac => {
                let features =
                    image.map(|spec| Cnn::read(&mut file, "actor.features_extractor", spec)).transpose()?;
                let mut layers = Vec::new();
                let mut n_in = mlp_in;
                for (k, &h) in cfg.architecture.actor_net_arch.iter().enumerate() {
                    let h = usize::try_from(h).map_err(|_| bad(format!("actor_net_arch[{k}] = {h}")))?;
                    layers.push(Dense::read(
                        &mut file,
                        &format!("actor.latent_pi.{}", 2 * k),
                        n_in,
                        h,
                        Activation::Relu,
                    )?);
                    n_in = h;
                }
                let mu = Dense::read(&mut file, "actor.mu", n_in, ad, Activation::Identity)?;
                let (log_std, sde_log_std) = if use_sde {
                    let sde = SdeLogStd::read(&mut file, "actor.log_std", n_in, ad)?
                        .ok_or_else(|| bad("a gSDE SAC model needs `actor.log_std` [H, A]".into()))?;
                    (None, Some(sde))
                } else {
                    (Some(Dense::read(&mut file, "actor.log_std", n_in, ad, Activation::Identity)?), None)
                };
                Net::Sac(SacNet { features, latent_pi: Mlp { layers }, mu, log_std, sde_log_std })
            }
            algo @ (Algo::ProtoSac | Algo::SharedPwNet | Algo::MixtureImitation) => {
                let specs = cfg
                    .architecture
                    .encoder
                    .as_ref()
                    .ok_or_else(|| bad("config has no architecture.encoder".into()))?;
                let sim_eps = cfg.sim_eps.ok_or_else(|| bad("config has no sim_eps".into()))? as f32;
                let cnn =
                    image.map(|spec| Cnn::read(&mut file, "encoder.features_extractor", spec)).transpose()?;
                let mut layers = Vec::new();
                let mut n_in = mlp_in;
                for (k, l) in specs.iter().enumerate() {
                    let (input, output) = match (usize::try_from(l.input), usize::try_from(l.output)) {
                        (Ok(i), Ok(o)) if i > 0 && o > 0 => (i, o),
                        _ => return Err(bad(format!("encoder layer {k}: sizes {} → {}", l.input, l.output))),
                    };
                    if input != n_in {
                        return Err(bad(format!(
                            "encoder layer {k} takes {} inputs, the previous layer gives {n_in}",
                            l.input
                        )));
                    }
                    layers.push(Dense::read(
                        &mut file,
                        &format!("encoder.{k}"),
                        input,
                        output,
                        l.activation,
                    )?);
                    n_in = output;
                }
                if layers.is_empty() {
                    return Err(bad("architecture.encoder is empty".into()));
                }
                let h = n_in;
                let n = file
                    .tensors
                    .get("actor.prototypes")
                    .map(|t| t.shape.first().copied().unwrap_or(0))
                    .ok_or_else(|| bad("missing tensor `actor.prototypes`".into()))?;
                if n == 0 {
                    return Err(bad("the model has no prototypes".into()));
                }
                let prototypes = file.take("actor.prototypes", &[n, h])?;
                let head = if algo == Algo::SharedPwNet {
                    if !file.tensors.contains_key("actor.prediction.weight")
                        && file.tensors.contains_key("actor.tau")
                    {
                        return Err(bad(LEGACY_SHARED_PW_NET.into()));
                    }
                    let weight = file.take("actor.prediction.weight", &[ad, n])?;
                    if weight.iter().any(|w| !w.is_finite()) {
                        return Err(bad("actor.prediction.weight must be finite".into()));
                    }
                    Head::Linear { weight }
                } else {
                    let tau = file.take("actor.tau", &[n])?;
                    let mu = file.take("actor.mu", &[n, ad])?;
                    let sigma = file.take("actor.sigma", &[n, ad])?;
                    if tau.iter().any(|t| !t.is_finite() || *t < 0.0)
                        || sigma.iter().any(|s| !s.is_finite() || *s <= 0.0)
                    {
                        return Err(bad(
                            "actor.tau must be finite and ≥ 0 and actor.sigma finite and > 0".into()
                        ));
                    }
                    Head::Mixture { tau, mu, sigma }
                };
                // A distilled model acts deterministically: its teacher's gSDE is not its own.
                let sde_log_std = if use_sde && algo == Algo::ProtoSac {
                    Some(SdeLogStd::read(&mut file, "actor.sde_log_std", h, ad)?.ok_or_else(|| {
                        bad("a gSDE ProtoSAC model needs `actor.sde_log_std` [H, A]".into())
                    })?)
                } else {
                    None
                };
                Net::Proto(ProtoNet {
                    cnn,
                    encoder: Mlp { layers },
                    n,
                    latent_dim: h,
                    act_dim: ad,
                    prototypes,
                    head,
                    sde_log_std,
                    sim_eps,
                    source_states: file.take_optional("actor.source_states", &[n, od])?,
                    source_steps: file.take_optional("actor.source_steps", &[n])?,
                    drift: file.take_optional("actor.drift", &[n])?,
                    nearest_states: file.take_optional("actor.nearest_states", &[n, od])?,
                })
            }
        };
        let info = ModelInfo {
            path: path.clone(),
            algo: cfg.algo,
            env_id: cfg.env_id,
            observation_space: cfg.observation_space,
            action_space: cfg.action_space,
            step: cfg.step,
            seed: cfg.seed,
            evaluation: cfg.evaluation.clone(),
            train_seconds: cfg.train_seconds,
            train_cpu: cfg.train_cpu.clone(),
        };
        Ok(Self { info, config: file.config, net })
    }

    pub fn obs_dim(&self) -> usize {
        self.info.observation_space.dim()
    }

    pub fn act_dim(&self) -> usize {
        self.info.action_space.dim()
    }

    /// The CNN's description for image observations.
    pub fn image_encoder(&self) -> Option<&ImageEncoderSpec> {
        match &self.net {
            Net::Sac(s) => s.features.as_ref().map(|c| &c.spec),
            Net::Proto(p) => p.cnn.as_ref().map(|c| &c.spec),
        }
    }

    pub fn proto(&self) -> Option<&ProtoNet> {
        match &self.net {
            Net::Proto(p) => Some(p),
            Net::Sac(_) => None,
        }
    }

    /// The prototype network, or an error saying that `what` needs prototypes.
    pub fn require_proto(&self, what: &str) -> Result<&ProtoNet> {
        self.proto().ok_or_else(|| {
            ExplainError::invalid(format!(
                "{} is a {} model; {what} needs prototypes",
                self.info.path.display(),
                self.info.algo
            ))
        })
    }

    pub fn n_prototypes(&self) -> usize {
        self.proto().map(|p| p.n).unwrap_or(0)
    }

    /// How the model's stochastic policy samples.
    pub fn distribution(&self) -> Distribution {
        match &self.net {
            Net::Sac(s) => s.distribution(),
            Net::Proto(p) => p.distribution(),
        }
    }

    /// Checks that `state` is an observation this model takes: the right length, finite.
    pub fn check_state(&self, state: &[f32]) -> Result<()> {
        if state.len() != self.obs_dim() {
            return Err(ExplainError::invalid(format!(
                "state has {} values, {} observations have {}",
                state.len(),
                self.info.env_id,
                self.obs_dim()
            )));
        }
        if let Some(i) = state.iter().position(|v| !v.is_finite()) {
            return Err(ExplainError::invalid(format!(
                "state value {i} is {}, not a finite number",
                state[i]
            )));
        }
        Ok(())
    }
}

/// Tensors that record where prototypes came from, NaN where never set
/// (docs/checkpoint-format.md); every other tensor inference reads must be finite.
const PROVENANCE_TENSORS: [&str; 4] =
    ["actor.source_states", "actor.source_steps", "actor.drift", "actor.nearest_states"];

/// Refuses a checkpoint whose tensors hold NaN or ±inf (NaN allowed in the provenance ones),
/// naming the tensor and the element: such a model answers every state with NaN, which the
/// explanation would have to invent numbers for.
fn check_tensors_finite(file: &ModelFile) -> std::result::Result<(), String> {
    let mut names: Vec<&String> = file.tensors.keys().collect();
    names.sort();
    for name in names {
        let nan_ok = PROVENANCE_TENSORS.contains(&name.as_str());
        let t = &file.tensors[name];
        if let Some(i) = t.data.iter().position(|v| v.is_infinite() || (!nan_ok && v.is_nan())) {
            return Err(format!("tensor `{name}` has a non-finite value ({} at element {i})", t.data[i]));
        }
    }
    Ok(())
}

/// Checks a checkpoint as every torch-free reader does ([`Model::load`]: its config and the
/// tensors inference needs), for callers that then load it another way (`protosac eval`
/// through tch), so both refuse the same files with the same message.
pub fn check_checkpoint(path: &Path) -> Result<()> {
    Model::load(path).map(|_| ())
}

/// A prototype policy restricted to some prototypes (pruning).
pub struct Masked<'a> {
    pub net: &'a ProtoNet,
    pub keep: &'a [bool],
    pub obs_dim: usize,
}

impl Policy for Masked<'_> {
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    fn act_dim(&self) -> usize {
        self.net.act_dim
    }
    fn deterministic_actions(&self, obs: &[f32], n: usize) -> Vec<f32> {
        let mut out = Vec::with_capacity(n * self.net.act_dim);
        for s in obs.chunks_exact(self.obs_dim).take(n) {
            let sims = self.net.similarities(&self.net.latent(s));
            out.extend(self.net.action(&sims, Some(self.keep)));
        }
        out
    }
}

impl Policy for Model {
    fn obs_dim(&self) -> usize {
        Model::obs_dim(self)
    }
    fn act_dim(&self) -> usize {
        Model::act_dim(self)
    }
    fn deterministic_actions(&self, obs: &[f32], n: usize) -> Vec<f32> {
        let od = self.obs_dim();
        let mut out = Vec::with_capacity(n * self.act_dim());
        for s in obs.chunks_exact(od).take(n) {
            match &self.net {
                Net::Sac(net) => out.extend(net.forward(s).mean.iter().map(|m| m.tanh())),
                Net::Proto(net) => {
                    let sims = net.similarities(&net.latent(s));
                    out.extend(net.action(&sims, None));
                }
            }
        }
        out
    }
}
