//! The deterministic policy as ONNX nodes: the second implementation of the torch-free
//! forward ([`crate::model`]) and of the explanation's numbers ([`crate::breakdown`]) that the
//! rules allow, held equal to them by the export test (cli/tests/integration/export_onnx.rs).
//! Each step names the Rust function it mirrors; the arithmetic is laid out in the same order,
//! so that float32 rounding stays close.

use super::graph::{Attr, Dim, GraphBuilder};
use super::proto::data_type;
use super::{outputs, INPUT};
use crate::cnn::Cnn;
use crate::config::Activation;
use crate::error::{ExplainError, Result};
use crate::model::{Dense, Head, Model, Net, ProtoNet, SacNet, LAYERNORM_EPS, SDE_CLIP_MEAN};
use inspector_envs::BoxSpace;

/// Squared distances are clamped to this before the square root ([`ProtoNet::similarities`]).
const MIN_SQ_DIST: f32 = 1e-30;

/// The graph of `model`'s deterministic policy with its explanation outputs.
pub fn build(model: &Model) -> Result<GraphBuilder> {
    let space = &model.info.action_space;
    if space.low.iter().chain(&space.high).any(|v| !v.is_finite()) {
        return Err(ExplainError::invalid(
            "the action space has non-finite bounds: no env-unit action to export",
        ));
    }
    let mut g = GraphBuilder::default();
    let obs = g.input(
        INPUT,
        &[Dim::Batch, Dim::Fixed(model.obs_dim())],
        "observations, one row per state, as the env returns them",
    );
    let (a, batch) = (model.act_dim(), Dim::Batch);
    match &model.net {
        Net::Sac(net) => {
            let mean = sac_mean(&mut g, &obs, net);
            let action = env_action(&mut g, &mean, space, "action");
            g.output(
                &action,
                outputs::ACTION,
                data_type::FLOAT,
                &[batch, Dim::Fixed(a)],
                outputs::ACTION_DOC,
            );
        }
        Net::Proto(net) => {
            let n = Dim::Fixed(net.n);
            let p = proto_outputs(&mut g, &obs, net, space)?;
            let f32 = data_type::FLOAT;
            g.output(&p.action, outputs::ACTION, f32, &[batch, Dim::Fixed(a)], outputs::ACTION_DOC);
            g.output(&p.similarity, outputs::SIMILARITIES, f32, &[batch, n], outputs::SIMILARITIES_DOC);
            g.output(&p.weights, outputs::WEIGHTS, f32, &[batch, n], outputs::WEIGHTS_DOC);
            let int64 = data_type::INT64;
            g.output(&p.most_active, outputs::MOST_ACTIVE, int64, &[batch], outputs::MOST_ACTIVE_DOC);
            let (name, doc) = (outputs::ACTION_WITHOUT_MOST_ACTIVE, outputs::ACTION_WITHOUT_MOST_ACTIVE_DOC);
            g.output(&p.without, name, f32, &[batch, Dim::Fixed(a)], doc);
        }
    }
    Ok(g)
}

/// act(x Wᵀ + b) ([`Dense::forward`]); `name` prefixes its constants.
fn dense(g: &mut GraphBuilder, x: &str, layer: &Dense, name: &str) -> String {
    let w = g.f32s(&format!("{name}.weight"), &[layer.n_out, layer.n_in], &layer.weight);
    let b = g.f32s(&format!("{name}.bias"), &[layer.n_out], &layer.bias);
    let y = g.node("Gemm", &[x, &w, &b], vec![Attr::Int("transB", 1)], name);
    match layer.activation {
        Activation::Identity => y,
        Activation::Relu => g.node("Relu", &[&y], vec![], name),
        Activation::LayerNormTanh => {
            // No affine part: scale 1, bias 0 (f_s's LayerNorm has none).
            let scale = g.f32s(&format!("{name}.ln_scale"), &[layer.n_out], &vec![1.0; layer.n_out]);
            let shift = g.f32s(&format!("{name}.ln_bias"), &[layer.n_out], &vec![0.0; layer.n_out]);
            let attrs = vec![Attr::Int("axis", -1), Attr::Float("epsilon", LAYERNORM_EPS)];
            let y = g.node("LayerNormalization", &[&y, &scale, &shift], attrs, name);
            g.node("Tanh", &[&y], vec![], name)
        }
    }
}

/// NatureCNN's features of flat H × W × C frames ([`Cnn::forward`]): to [B, C, H, W], scaled,
/// each convolution (no padding) with ReLU, flattened in (C, H, W) order, the linear layer.
fn cnn_features(g: &mut GraphBuilder, obs: &str, cnn: &Cnn, prefix: &str) -> String {
    let s = &cnn.spec;
    let shape =
        g.i64s(&format!("{prefix}.frame_shape"), &[-1, s.height as i64, s.width as i64, s.channels as i64]);
    let x = g.node("Reshape", &[obs, &shape], vec![], "frame_hwc");
    let x = g.node("Transpose", &[&x], vec![Attr::Ints("perm", vec![0, 3, 1, 2])], "frame_chw");
    let scale = g.scalar(&format!("{prefix}.scale"), s.scale);
    let mut x = g.node("Mul", &[&x, &scale], vec![], "frame_scaled");
    let (convs, linear) = cnn.layers();
    for (k, (spec, in_channels, weight, bias)) in convs.into_iter().enumerate() {
        let name = format!("{prefix}.cnn.{}", 2 * k);
        let (kk, st) = (spec.kernel as i64, spec.stride as i64);
        let w = g.f32s(
            &format!("{name}.weight"),
            &[spec.out_channels, in_channels, spec.kernel, spec.kernel],
            weight,
        );
        let b = g.f32s(&format!("{name}.bias"), &[spec.out_channels], bias);
        let attrs = vec![Attr::Ints("kernel_shape", vec![kk, kk]), Attr::Ints("strides", vec![st, st])];
        let y = g.node("Conv", &[&x, &w, &b], attrs, &name);
        x = g.node("Relu", &[&y], vec![], &name);
    }
    let flat = g.node("Flatten", &[&x], vec![Attr::Int("axis", 1)], "cnn_flat");
    dense(g, &flat, linear, &format!("{prefix}.linear.0"))
}

/// SAC's mean before tanh ([`SacNet::forward`]): latent_pi, the mean layer, gSDE's clip.
fn sac_mean(g: &mut GraphBuilder, obs: &str, net: &SacNet) -> String {
    let mut x = match &net.features {
        Some(cnn) => cnn_features(g, obs, cnn, "actor.features_extractor"),
        None => obs.to_string(),
    };
    for (k, layer) in net.latent_pi.layers.iter().enumerate() {
        x = dense(g, &x, layer, &format!("actor.latent_pi.{}", 2 * k));
    }
    let mean = dense(g, &x, &net.mu, "actor.mu");
    if net.sde_log_std.is_none() {
        return mean;
    }
    let lo = g.scalar("sde_clip_min", -SDE_CLIP_MEAN);
    let hi = g.scalar("sde_clip_max", SDE_CLIP_MEAN);
    g.node("Clip", &[&mean, &lo, &hi], vec![], "mean_clipped")
}

/// tanh(mean) in env units: lo + 0.5·(a + 1)·(hi − lo) ([`BoxSpace::unscale`]).
fn env_action(g: &mut GraphBuilder, mean: &str, space: &BoxSpace, hint: &str) -> String {
    let a = g.node("Tanh", &[mean], vec![], hint);
    let one = constant_once(g, "one", 1.0);
    let half = constant_once(g, "half", 0.5);
    // One copy of the bounds, shared by the action and the counterfactual.
    let (low, span) = if g.has_constant("action_low") {
        ("action_low".to_string(), "action_span".to_string())
    } else {
        let span: Vec<f32> = space.low.iter().zip(&space.high).map(|(lo, hi)| hi - lo).collect();
        (g.f32s("action_low", &[space.low.len()], &space.low), g.f32s("action_span", &[span.len()], &span))
    };
    let x = g.node("Add", &[&a, &one], vec![], hint);
    let x = g.node("Mul", &[&half, &x], vec![], hint);
    let x = g.node("Mul", &[&x, &span], vec![], hint);
    g.node("Add", &[&low, &x], vec![], hint)
}

/// A scalar constant shared by every node that needs it.
fn constant_once(g: &mut GraphBuilder, name: &str, v: f32) -> String {
    if g.has_constant(name) {
        name.to_string()
    } else {
        g.scalar(name, v)
    }
}

/// The names of a prototype model's output values.
struct ProtoValues {
    action: String,
    similarity: String,
    weights: String,
    most_active: String,
    without: String,
}

/// f_s, eq. 8, the prediction layer and the counterfactual ([`crate::breakdown::proto_breakdown`]).
fn proto_outputs(g: &mut GraphBuilder, obs: &str, net: &ProtoNet, space: &BoxSpace) -> Result<ProtoValues> {
    // z = f_s(s) (ProtoNet::latent), from the CNN's features for image observations.
    let mut z = match &net.cnn {
        Some(cnn) => cnn_features(g, obs, cnn, "encoder.features_extractor"),
        None => obs.to_string(),
    };
    for (k, layer) in net.encoder.layers.iter().enumerate() {
        z = dense(g, &z, layer, &format!("encoder.{k}"));
    }
    // d_i = sqrt(max(‖z − p_i‖², 1e-30)), sim_i = log((d_i + 1)/(d_i + ε)) (eq. 8,
    // ProtoNet::similarities): z [B, H] against the prototypes [N, H] as [B, N, H].
    let (n, h, a) = (net.n, net.latent_dim, net.act_dim);
    let protos = g.f32s("actor.prototypes", &[n, h], &net.prototypes);
    let axis1 = g.i64s("axis_1", &[1]);
    let axis2 = g.i64s("axis_2", &[2]);
    let zu = g.node("Unsqueeze", &[&z, &axis1], vec![], "latent_row");
    let diff = g.node("Sub", &[&zu, &protos], vec![], "diff");
    let sq = g.node("Mul", &[&diff, &diff], vec![], "diff_sq");
    let sq = g.node("ReduceSum", &[&sq, &axis2], vec![Attr::Int("keepdims", 0)], "sq_distance");
    let min_sq = g.scalar("min_sq_distance", MIN_SQ_DIST);
    let sq = g.node("Max", &[&sq, &min_sq], vec![], "sq_distance_clamped");
    let d = g.node("Sqrt", &[&sq], vec![], "distance");
    let one = constant_once(g, "one", 1.0);
    let eps = g.scalar("sim_eps", net.sim_eps);
    let num = g.node("Add", &[&d, &one], vec![], "sim_num");
    let den = g.node("Add", &[&d, &eps], vec![], "sim_den");
    let ratio = g.node("Div", &[&num, &den], vec![], "sim_ratio");
    let sim = g.node("Log", &[&ratio], vec![], "similarity");

    // The prediction layer over all prototypes (Head::output with keep = None), and the mask
    // of the most active prototype, argmax of the weights, the first on ties (breakdown::argmax).
    let (weights, mean, head) = match &net.head {
        Head::Mixture { tau, mu, .. } => {
            let tau = g.f32s("actor.tau", &[n], tau);
            let mu = g.f32s("actor.mu", &[n, a], mu);
            let logits = g.node("Mul", &[&tau, &sim], vec![], "logits");
            let weights = g.node("Softmax", &[&logits], vec![Attr::Int("axis", -1)], "weights");
            let mean = g.node("MatMul", &[&weights, &mu], vec![], "mean");
            (weights, mean, MixtureOrLinear::Mixture { logits, mu })
        }
        Head::Linear { weight } => {
            if net.sim_eps >= 1.0 {
                // Then similarities are ≤ 0, and the weights sim_i / Σ sim are not a share.
                return Err(ExplainError::invalid(format!(
                    "sim_eps is {} (≥ 1): the linear head's weights are undefined",
                    net.sim_eps
                )));
            }
            // W [A, N] as the [N, A] right factor of sim [B, N].
            let wt: Vec<f32> = (0..n).flat_map(|i| (0..a).map(move |j| weight[j * n + i])).collect();
            let wt = g.f32s("actor.prediction.weight_t", &[n, a], &wt);
            let total = g.node("ReduceSum", &[&sim, &axis1], vec![Attr::Int("keepdims", 1)], "sim_total");
            let weights = g.node("Div", &[&sim, &total], vec![], "weights");
            let mean = g.node("MatMul", &[&sim, &wt], vec![], "mean");
            (weights, mean, MixtureOrLinear::Linear { wt })
        }
    };
    let most_active =
        g.node("ArgMax", &[&weights], vec![Attr::Int("axis", 1), Attr::Int("keepdims", 0)], "most_active");
    let index = g.i64s("prototype_index", &(0..n as i64).collect::<Vec<_>>());
    let top = g.node("Unsqueeze", &[&most_active, &axis1], vec![], "most_active_col");
    let mask = g.node("Equal", &[&top, &index], vec![], "most_active_mask");

    // The prediction without it (breakdown::without_most_active): P renormalised over the
    // rest (the softmax of the other logits), or its term W_{·i}·sim_i dropped from eq. 9.
    // With a single prototype nothing is left: the prediction is 0, as Head::output's.
    let mean_without = match head {
        _ if n == 1 => g.node("Sub", &[&mean, &mean], vec![], "mean_without"),
        MixtureOrLinear::Mixture { logits, mu } => {
            let minus_inf = g.scalar("minus_inf", f32::NEG_INFINITY);
            let rest = g.node("Where", &[&mask, &minus_inf, &logits], vec![], "logits_without");
            let w = g.node("Softmax", &[&rest], vec![Attr::Int("axis", -1)], "weights_without");
            g.node("MatMul", &[&w, &mu], vec![], "mean_without")
        }
        MixtureOrLinear::Linear { wt } => {
            let zero = g.scalar("zero", 0.0);
            let rest = g.node("Where", &[&mask, &zero, &sim], vec![], "sim_without");
            g.node("MatMul", &[&rest, &wt], vec![], "mean_without")
        }
    };
    let action = env_action(g, &mean, space, "action");
    let without = env_action(g, &mean_without, space, "action_without");
    Ok(ProtoValues { action, similarity: sim, weights, most_active, without })
}

/// What the counterfactual needs of each head.
enum MixtureOrLinear {
    Mixture { logits: String, mu: String },
    Linear { wt: String },
}
