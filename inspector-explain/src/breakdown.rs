//! The explanation of one state (DESIGN.md contract, `GET /explain`, `protosac explain`):
//! the latent z, every prototype's distance, similarity (eq. 8), τ, weight P_i (eq. 10),
//! Gaussian and contribution P_i·μ_i to μ_z (eq. 11), the action, and the counterfactual
//! action without the most active prototype (the paper's fidelity test, Table 3).

use crate::error::Result;
use crate::model::{Mixture, Model, Net, ProtoNet, Similarities};
use serde::{Deserialize, Serialize};

/// One prototype's part in an explanation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PrototypeTerm {
    pub index: usize,
    /// ‖z − p_i‖₂.
    pub distance: f32,
    /// log((d + 1)/(d + ε)), eq. 8.
    pub similarity: f32,
    pub tau: f32,
    /// P_i, eq. 10.
    pub weight: f32,
    /// μ_i and σ_i, before tanh.
    pub mu: Vec<f32>,
    pub sigma: Vec<f32>,
    /// The action this prototype alone would take, tanh(μ_i), in env units.
    pub action_mode: Vec<f32>,
    /// P_i·μ_i: its share of μ_z.
    pub contribution: Vec<f32>,
}

/// The breakdown of one state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Explanation {
    pub model: String,
    pub state: Vec<f32>,
    /// z = f_s(s) (ProtoSAC); the actor's last hidden layer (SAC).
    pub latent: Vec<f32>,
    /// The deterministic action in env units.
    pub action: Vec<f32>,
    /// μ_z and σ_z before tanh (SAC: the actor's mean and std; std is null with gSDE).
    pub mean: Vec<f32>,
    pub std: Option<Vec<f32>>,
    /// argmax_i P_i (null for models without prototypes).
    pub most_active: Option<usize>,
    /// The action in env units with the most active prototype removed and P renormalised.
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

/// The paper's fidelity test for one state, from its logits: (most active prototype, action
/// in [-1, 1] without it, squared deviation from the full action `full`).
pub fn without_most_active(
    net: &ProtoNet,
    logits: &[f32],
    weights: &[f32],
    full: &[f32],
) -> (usize, Vec<f32>, f32) {
    let top = argmax(weights);
    let mut keep = vec![true; net.n];
    keep[top] = false;
    let a = net.action_from_logits(logits, Some(&keep));
    let dev = squared_deviation(full, &a);
    (top, a, dev)
}

/// The numbers of one ProtoSAC explanation, before they are laid out (shared by [`explain`]
/// and the server's JSON writer).
pub struct ProtoBreakdown {
    pub latent: Vec<f32>,
    pub similarities: Similarities,
    pub mixture: Mixture,
    /// tanh(μ_z), in [-1, 1].
    pub action: Vec<f32>,
    pub most_active: usize,
    /// The action in [-1, 1] without the most active prototype.
    pub without_most_active: Vec<f32>,
    pub deviation: f32,
    /// Prototype indices by weight, descending (index on ties).
    pub order: Vec<usize>,
}

/// Eq. 8–11 and the counterfactual for one (checked) state.
pub fn proto_breakdown(net: &ProtoNet, state: &[f32]) -> ProtoBreakdown {
    let latent = net.latent(state);
    let similarities = net.similarities(&latent);
    let mixture = net.mixture(&similarities.logits, None);
    let action: Vec<f32> = mixture.mean.iter().map(|m| m.tanh()).collect();
    let (most_active, without_most_active, deviation) =
        without_most_active(net, &similarities.logits, &mixture.weights, &action);
    let mut order: Vec<usize> = (0..net.n).collect();
    order.sort_by(|&i, &j| mixture.weights[j].total_cmp(&mixture.weights[i]).then(i.cmp(&j)));
    ProtoBreakdown {
        latent,
        similarities,
        mixture,
        action,
        most_active,
        without_most_active,
        deviation,
        order,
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
            let a: Vec<f32> = out.mean.iter().map(|m| m.tanh()).collect();
            Ok(Explanation {
                model: model_id.to_string(),
                state: state.to_vec(),
                latent: out.latent,
                action: space.unscale(&a),
                mean: out.mean,
                std: out.std,
                most_active: None,
                action_without_most_active: None,
                deviation: None,
                n_prototypes: 0,
                prototypes: Vec::new(),
            })
        }
        Net::Proto(net) => {
            let b = proto_breakdown(net, state);
            let mut order = b.order;
            order.truncate(top.unwrap_or(net.n));
            let (sims, mix) = (&b.similarities, &b.mixture);
            let prototypes = order
                .into_iter()
                .map(|i| {
                    let mu = net.mu_of(i).to_vec();
                    let w = mix.weights[i];
                    let mode: Vec<f32> = mu.iter().map(|m| m.tanh()).collect();
                    PrototypeTerm {
                        index: i,
                        distance: sims.distance[i],
                        similarity: sims.similarity[i],
                        tau: net.tau[i],
                        weight: w,
                        contribution: mu.iter().map(|m| w * m).collect(),
                        action_mode: space.unscale(&mode),
                        sigma: net.sigma_of(i).to_vec(),
                        mu,
                    }
                })
                .collect();
            let (z, mix) = (b.latent, b.mixture);
            let (a, without, dev, top_i) = (b.action, b.without_most_active, b.deviation, b.most_active);
            Ok(Explanation {
                model: model_id.to_string(),
                state: state.to_vec(),
                latent: z,
                action: space.unscale(&a),
                mean: mix.mean,
                std: Some(mix.std),
                most_active: Some(top_i),
                action_without_most_active: Some(space.unscale(&without)),
                deviation: Some(dev),
                n_prototypes: net.n,
                prototypes,
            })
        }
    }
}
