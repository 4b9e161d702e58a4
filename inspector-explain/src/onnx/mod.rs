//! ONNX export of a checkpoint's deterministic policy (`protosac export --onnx`), carrying the
//! explanation with it: for prototype models the graph also outputs the similarities (eq. 8),
//! the weights P, the most active prototype and the action without it, the numbers
//! `protosac explain` gives (docs/onnx-export.md).
//!
//! - [`proto`]: the subset of onnx.proto3 we write, as prost messages (no protoc here);
//! - [`graph`]: a small graph builder (constants, nodes, typed inputs and outputs);
//! - [`policy`]: the policy and its explanation as ONNX nodes.
//!
//! Why here and not in the CLI: the graph is a second implementation of this crate's forward
//! ([`crate::model`], [`crate::breakdown`]); it reads the same loaded [`Model`], needs no
//! libtorch, and sits beside what it must stay equal to.

pub mod graph;
pub mod policy;
pub mod proto;

use crate::error::Result;
use crate::model::Model;
use prost::Message;

/// The graph's one input: observations [batch, obs_dim], float32.
pub const INPUT: &str = "obs";

/// The graph's outputs, by name, with what each holds.
pub mod outputs {
    pub const ACTION: &str = "action";
    pub const ACTION_DOC: &str =
        "the deterministic action in env units, tanh of the prediction mapped onto the action bounds";
    pub const SIMILARITIES: &str = "similarities";
    pub const SIMILARITIES_DOC: &str = "sim_i = log((d_i + 1)/(d_i + eps)), d_i = |z - p_i| (eq. 8)";
    pub const WEIGHTS: &str = "weights";
    pub const WEIGHTS_DOC: &str =
        "P_i = softmax(tau * sim)_i (ProtoSAC, eq. 10) or sim_i / sum(sim) (Shared-PW-Net); sums to 1";
    pub const MOST_ACTIVE: &str = "most_active";
    pub const MOST_ACTIVE_DOC: &str = "argmax of the weights (the first on ties), int64";
    pub const ACTION_WITHOUT_MOST_ACTIVE: &str = "action_without_most_active";
    pub const ACTION_WITHOUT_MOST_ACTIVE_DOC: &str =
        "the action in env units with the most active prototype removed (P renormalised over the rest, \
         or its term dropped from eq. 9)";
}

/// The names of the outputs `model`'s graph has, in order.
pub fn output_names(model: &Model) -> Vec<&'static str> {
    if model.proto().is_some() {
        vec![
            outputs::ACTION,
            outputs::SIMILARITIES,
            outputs::WEIGHTS,
            outputs::MOST_ACTIVE,
            outputs::ACTION_WITHOUT_MOST_ACTIVE,
        ]
    } else {
        vec![outputs::ACTION]
    }
}

/// The ONNX model of `model`'s deterministic policy, serialised (the bytes of a `.onnx` file).
/// Refuses, with a message saying why, what it cannot express (see [`policy::build`]).
pub fn export(model: &Model) -> Result<Vec<u8>> {
    let graph = policy::build(model)?;
    let info = &model.info;
    let metadata = vec![
        ("env_id".to_string(), info.env_id.clone()),
        ("algo".to_string(), info.algo.to_string()),
        ("step".to_string(), info.step.to_string()),
        ("seed".to_string(), info.seed.to_string()),
        ("n_prototypes".to_string(), model.n_prototypes().to_string()),
        ("outputs".to_string(), output_names(model).join(",")),
        // The whole checkpoint config, as written: what trained it and on which spaces.
        ("protosac_config".to_string(), model.config.to_string()),
    ];
    let doc = format!(
        "{} policy for {} (step {}), exported by protosac-inspector: input `{INPUT}` [batch, {}]",
        info.algo,
        info.env_id,
        info.step,
        model.obs_dim()
    );
    Ok(graph.finish(&format!("{}_{}", info.algo, info.env_id), &doc, metadata).encode_to_vec())
}
