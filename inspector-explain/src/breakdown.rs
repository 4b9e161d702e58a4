//! The explanation of one state (DESIGN.md contract, `GET /explain`, `protosac explain`):
//! the latent z, every prototype's distance and similarity (eq. 8), its weight and its
//! contribution to the prediction, the action, and the counterfactual action without the most
//! active prototype (the paper's fidelity test, Table 3). Two prediction layers:
//! - ProtoSAC's mixture (eq. 10–11): weight P_i, contribution P_i·μ_i, with τ_i, μ_i, σ_i;
//! - Shared-PW-Net's linear layer (eq. 9): contribution W_{·i}·sim_i, weight sim_i / Σ sim,
//!   with W's column; no τ, μ or σ.

use crate::error::{ExplainError, Result};
use crate::model::{Distribution, Head, HeadOutput, Model, Net, ProtoNet, Similarities};
use serde::{Deserialize, Serialize};

/// Which prediction layer turns similarities into the action.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HeadKind {
    /// Eq. 10–11 (ProtoSAC).
    Mixture,
    /// Eq. 9 (Shared-PW-Net).
    Linear,
}

impl HeadKind {
    pub fn of(net: &ProtoNet) -> Self {
        match net.head {
            Head::Mixture { .. } => HeadKind::Mixture,
            Head::Linear { .. } => HeadKind::Linear,
        }
    }
}

/// One prototype's part in an explanation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PrototypeTerm {
    pub index: usize,
    /// ‖z − p_i‖₂.
    pub distance: f32,
    /// log((d + 1)/(d + ε)), eq. 8: the prototype layer's activation.
    pub similarity: f32,
    /// Mixture: P_i (eq. 10). Linear: sim_i / Σ_k sim_k. Sums to 1; the list is sorted by it.
    pub weight: f32,
    /// Its additive share of `mean`: P_i·μ_i (eq. 11) or W_{·i}·sim_i (eq. 9).
    pub contribution: Vec<f32>,
    /// τ_i (mixture; null for the linear layer, which has none).
    pub tau: Option<f32>,
    /// μ_i before tanh (mixture).
    pub mu: Option<Vec<f32>>,
    /// σ_i (mixture, when the agent samples from the σ_i; null under gSDE, where they are not
    /// trained and the noise comes from the latent, see `Explanation::std`).
    pub sigma: Option<Vec<f32>>,
    /// The action this prototype alone would take, tanh(μ_i), in env units (mixture).
    pub action_mode: Option<Vec<f32>>,
    /// W_{·i}: prototype i's column of the prediction layer, one weight per action dimension
    /// (linear).
    pub prediction_weight: Option<Vec<f32>>,
}

/// The breakdown of one state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Explanation {
    pub model: String,
    pub state: Vec<f32>,
    /// z = f_s(s) (prototype models); the actor's last hidden layer (SAC).
    pub latent: Vec<f32>,
    /// The deterministic action in env units.
    pub action: Vec<f32>,
    /// The action before tanh: μ_z (eq. 11), W·sim (eq. 9), or SAC's (clipped) mean.
    pub mean: Vec<f32>,
    /// The std of the distribution the agent samples from at this state, before tanh (see
    /// `distribution`); null for a deterministic model.
    pub std: Option<Vec<f32>>,
    /// `gaussian` (σ_z, or SAC's std head), `gsde` (sqrt(φ(s)²·std² + 1e-6)), `deterministic`.
    pub distribution: Distribution,
    /// The prediction layer (null for SAC).
    pub head: Option<HeadKind>,
    /// argmax_i of the weights: the prototype with the largest similarity for the linear
    /// layer, the largest P_i for the mixture (null for models without prototypes).
    pub most_active: Option<usize>,
    /// The action in env units with the most active prototype removed (its term dropped from
    /// eq. 9, or P renormalised over the rest).
    pub action_without_most_active: Option<Vec<f32>>,
    /// Mean over action dimensions of the squared difference of the two actions, in
    /// normalised units [-1, 1].
    pub deviation: Option<f32>,
    pub n_prototypes: usize,
    /// Sorted by weight, descending (the `top` largest when asked for fewer).
    pub prototypes: Vec<PrototypeTerm>,
}

/// Mean over dimensions of (a − b)².
pub fn squared_deviation(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>() / a.len().max(1) as f32
}

/// The index of the largest weight (the first on ties).
pub fn argmax(xs: &[f32]) -> usize {
    let mut best = 0;
    for (i, &x) in xs.iter().enumerate() {
        if x > xs[best] {
            best = i;
        }
    }
    best
}

/// The paper's fidelity test for one state: (most active prototype, action in [-1, 1]
/// without it, squared deviation from the full action `full`).
pub fn without_most_active(
    net: &ProtoNet,
    sims: &Similarities,
    weights: &[f32],
    full: &[f32],
) -> (usize, Vec<f32>, f32) {
    let top = argmax(weights);
    let mut keep = vec![true; net.n];
    keep[top] = false;
    let a = net.action(sims, Some(&keep));
    let dev = squared_deviation(full, &a);
    (top, a, dev)
}

/// The numbers of one prototype explanation, before they are laid out (shared by [`explain`]
/// and the server's JSON writer).
pub struct ProtoBreakdown {
    pub latent: Vec<f32>,
    pub similarities: Similarities,
    pub output: HeadOutput,
    /// The std the agent samples with (gSDE's, σ_z, or none).
    pub std: Option<Vec<f32>>,
    /// tanh of the prediction, in [-1, 1].
    pub action: Vec<f32>,
    pub most_active: usize,
    /// The action in [-1, 1] without the most active prototype.
    pub without_most_active: Vec<f32>,
    pub deviation: f32,
    /// Prototype indices by weight, descending (index on ties).
    pub order: Vec<usize>,
}

/// Eq. 8 and the prediction layer, and the counterfactual, for one (checked) state; an
/// [`ExplainError::Overflow`] naming the first quantity that is not finite (a state of 1e38
/// overflows f_s), never a breakdown with NaN in it.
pub fn proto_breakdown(net: &ProtoNet, state: &[f32]) -> Result<ProtoBreakdown> {
    let latent = net.latent(state);
    ExplainError::check_finite("the latent z", &latent)?;
    let similarities = net.similarities(&latent);
    ExplainError::check_finite("the distance to a prototype", &similarities.distance)?;
    ExplainError::check_finite("the similarity to a prototype", &similarities.similarity)?;
    let output = net.output(&similarities, None);
    ExplainError::check_finite("the weight of a prototype", &output.weights)?;
    ExplainError::check_finite("the mean action before tanh", &output.mean)?;
    let action: Vec<f32> = output.mean.iter().map(|m| m.tanh()).collect();
    let (most_active, without_most_active, deviation) =
        without_most_active(net, &similarities, &output.weights, &action);
    ExplainError::check_finite("the action without the most active prototype", &without_most_active)?;
    let mut order: Vec<usize> = (0..net.n).collect();
    order.sort_by(|&i, &j| output.weights[j].total_cmp(&output.weights[i]).then(i.cmp(&j)));
    let std = net.sampling_std(&latent, &output);
    if let Some(std) = &std {
        ExplainError::check_finite("the std", std)?;
    }
    Ok(ProtoBreakdown {
        latent,
        similarities,
        output,
        std,
        action,
        most_active,
        without_most_active,
        deviation,
        order,
    })
}

/// A prototype's state-free fields: (τ, μ, σ, action mode, W column), each where its head
/// has it (see [`PrototypeTerm`]).
pub type StaticTerm = (Option<f32>, Option<Vec<f32>>, Option<Vec<f32>>, Option<Vec<f32>>, Option<Vec<f32>>);

pub fn static_term(model: &Model, net: &ProtoNet, i: usize) -> StaticTerm {
    let a = net.act_dim;
    match &net.head {
        Head::Mixture { tau, mu, sigma } => {
            let mu = mu[i * a..(i + 1) * a].to_vec();
            let mode: Vec<f32> = mu.iter().map(|m| m.tanh()).collect();
            let sigma = net.sigma_is_sampled().then(|| sigma[i * a..(i + 1) * a].to_vec());
            (Some(tau[i]), Some(mu), sigma, Some(model.info.action_space.unscale(&mode)), None)
        }
        Head::Linear { weight } => {
            (None, None, None, None, Some((0..a).map(|j| weight[j * net.n + i]).collect()))
        }
    }
}

/// Explains `state` (an observation; checked) under `model`; `top` keeps the K heaviest
/// prototypes in the list (the action and the counterfactual always use all of them).
pub fn explain(model: &Model, model_id: &str, state: &[f32], top: Option<usize>) -> Result<Explanation> {
    model.check_state(state)?;
    let space = &model.info.action_space;
    match &model.net {
        Net::Sac(net) => {
            let out = net.forward(state);
            ExplainError::check_finite("the actor's last hidden layer", &out.latent)?;
            ExplainError::check_finite("the mean action before tanh", &out.mean)?;
            ExplainError::check_finite("the std", &out.std)?;
            let a: Vec<f32> = out.mean.iter().map(|m| m.tanh()).collect();
            Ok(Explanation {
                model: model_id.to_string(),
                state: state.to_vec(),
                latent: out.latent,
                action: space.unscale(&a),
                mean: out.mean,
                std: Some(out.std),
                distribution: net.distribution(),
                head: None,
                most_active: None,
                action_without_most_active: None,
                deviation: None,
                n_prototypes: 0,
                prototypes: Vec::new(),
            })
        }
        Net::Proto(net) => {
            let b = proto_breakdown(net, state)?;
            let mut order = b.order.clone();
            order.truncate(top.unwrap_or(net.n));
            let prototypes = order
                .into_iter()
                .map(|i| {
                    let (tau, mu, sigma, action_mode, prediction_weight) = static_term(model, net, i);
                    PrototypeTerm {
                        index: i,
                        distance: b.similarities.distance[i],
                        similarity: b.similarities.similarity[i],
                        weight: b.output.weights[i],
                        contribution: net.contribution(i, &b.similarities, &b.output),
                        tau,
                        mu,
                        sigma,
                        action_mode,
                        prediction_weight,
                    }
                })
                .collect();
            Ok(Explanation {
                model: model_id.to_string(),
                state: state.to_vec(),
                action: space.unscale(&b.action),
                mean: b.output.mean,
                std: b.std,
                distribution: net.distribution(),
                head: Some(HeadKind::of(net)),
                latent: b.latent,
                most_active: Some(b.most_active),
                action_without_most_active: Some(space.unscale(&b.without_most_active)),
                deviation: Some(b.deviation),
                n_prototypes: net.n,
                prototypes,
            })
        }
    }
}
