//! The exported model: one prototype per slot, the prediction layer's tensors, the source
//! states, and the config (docs/shared-pw-net.md, docs/checkpoint-format.md).

use super::collect::{DistillData, Teacher};
use super::net::{encode_rows, SharedPwNet};
use super::{DistillHyperparams, DistillInfo, PredictionLayer};
use crate::checkpoint::{Architecture, CheckpointConfig, LayerSpec, FORMAT_VERSION};
use crate::explain::model::Activation;
use tch::Tensor;

/// The encoder's layer list: the teacher's latent_pi (ReLU), the projection's hidden layers
/// (ReLU) and its last layer (`layernorm_tanh`).
pub(super) fn encoder_spec(teacher: &Teacher, net: &SharedPwNet) -> Vec<LayerSpec> {
    let teacher_layers = teacher.actor.latent_pi.layers.iter().map(|l| (l.weight.size(), Activation::Relu));
    let n = net.projection.len();
    let projection = net.projection.iter().enumerate().map(|(k, l)| {
        (l.weight.size(), if k + 1 < n { Activation::Relu } else { Activation::LayerNormTanh })
    });
    teacher_layers
        .chain(projection)
        .map(|(size, activation)| LayerSpec { input: size[1], output: size[0], activation })
        .collect()
}

/// The interpretable tensors (docs/checkpoint-format.md) of the exported model, one prototype
/// per slot, plus `distill.pool` and `distill.slot_logits` so the selection can be audited.
pub(super) fn export_tensors(
    net: &SharedPwNet,
    teacher: &Teacher,
    data: &DistillData,
    h: &Tensor,
    train: &[usize],
) -> Vec<(String, Tensor)> {
    let mut out = Vec::new();
    let mut k = 0;
    for (w, b) in teacher.latent_layers() {
        out.push((format!("encoder.{k}.weight"), w));
        out.push((format!("encoder.{k}.bias"), b));
        k += 1;
    }
    for l in &net.projection {
        out.push((format!("encoder.{k}.weight"), l.weight.detach().copy()));
        out.push((format!("encoder.{k}.bias"), l.bias.detach().copy()));
        k += 1;
    }
    let od = data.obs_dim;
    let assignment = net.assignment();
    let n_slots = assignment.len() as i64;
    let prototypes = tch::no_grad(|| net.slot_prototypes(&net.assignment_matrix()));
    let mut sources = Vec::with_capacity(assignment.len() * od);
    let mut source_steps = Vec::with_capacity(assignment.len());
    for &j in &assignment {
        match net.pool_sources[j as usize] {
            Some(row) => {
                sources.extend_from_slice(data.state(row));
                source_steps.push(data.steps[row] as f32);
            }
            None => {
                sources.extend(std::iter::repeat_n(f32::NAN, od));
                source_steps.push(f32::NAN);
            }
        }
    }
    let z = encode_rows(net, h, train);
    let (arg, drift) = net.nearest(&prototypes, &z);
    let nearest: Vec<f32> = arg.iter().flat_map(|&b| data.state(train[b as usize]).to_vec()).collect();
    out.push(("actor.prototypes".into(), prototypes));
    match net.layer {
        PredictionLayer::Linear => {
            out.push(("actor.prediction.weight".into(), net.prediction.detach().copy()))
        }
        PredictionLayer::Mixture => {
            out.push(("actor.tau".into(), net.tau().detach()));
            out.push(("actor.mu".into(), net.mu.detach().copy()));
            out.push(("actor.sigma".into(), net.sigma().detach()));
        }
    }
    out.push(("actor.source_states".into(), Tensor::from_slice(&sources).view([n_slots, od as i64])));
    out.push(("actor.source_steps".into(), Tensor::from_slice(&source_steps)));
    out.push(("actor.nearest_states".into(), Tensor::from_slice(&nearest).view([n_slots, od as i64])));
    out.push(("actor.drift".into(), Tensor::from_slice(&drift)));
    out.push(("distill.pool".into(), net.pool.detach().copy()));
    out.push(("distill.slot_logits".into(), net.slot_logits.detach().copy()));
    out
}

pub(super) fn export_config(
    teacher: &Teacher,
    hp: &DistillHyperparams,
    net: &SharedPwNet,
    info: &DistillInfo,
    seed: u64,
    collected: u64,
    gradient_steps: u64,
) -> CheckpointConfig {
    let tc = &teacher.config;
    CheckpointConfig {
        format_version: FORMAT_VERSION,
        algo: hp.prediction_layer.algo(),
        env_id: tc.env_id.clone(),
        observation_space: tc.observation_space.clone(),
        action_space: tc.action_space.clone(),
        architecture: Architecture {
            image_encoder: None,
            actor_net_arch: vec![],
            critic_net_arch: vec![],
            n_critics: 0,
            activation: Activation::Relu,
            encoder: Some(encoder_spec(teacher, net)),
            action_encoder: None,
            n_prototypes: Some(net.n_slots()),
            latent_dim: Some(hp.latent_dim),
        },
        // The teacher's training hyperparameters: the RL behind this model.
        hyperparams: tc.hyperparams.clone(),
        // Env interaction behind the model: the teacher's training plus the collection.
        step: tc.step + collected,
        updates: gradient_steps,
        episodes: info.collection_episodes as u64,
        seed,
        ent_coef: tc.ent_coef,
        created_by: format!("protosac {}", env!("CARGO_PKG_VERSION")),
        sim_eps: Some(hp.sim_eps),
        protosac: None,
        distill: Some(info.clone()),
        observation_normalization: "none".into(),
        evaluation: None,
        train_seconds: None,
        train_cpu: None,
    }
}
