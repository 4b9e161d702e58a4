//! A small builder for ONNX graphs: constant tensors (initializers), nodes with generated
//! output names, typed inputs and outputs, and the model around them.

use super::proto::{
    attribute_type, data_type, AttributeProto, Dimension, DimensionValue, GraphProto, ModelProto, NodeProto,
    OperatorSetIdProto, StringStringEntryProto, TensorProto, TensorShapeProto, TypeProto, TypeProtoTensor,
    ValueInfoProto,
};

/// The ONNX operator set the graphs are written against (LayerNormalization needs 17).
pub const OPSET: i64 = 17;
/// The IR version that goes with opset 17 (ONNX 1.12's): onnxruntime has read it since 1.12.
pub const IR_VERSION: i64 = 8;

/// A dimension of a value's shape: fixed, or the symbolic batch size.
#[derive(Clone, Copy, Debug)]
pub enum Dim {
    Fixed(usize),
    Batch,
}

/// The name of the symbolic batch dimension in inputs and outputs.
pub const BATCH: &str = "batch";

/// A node attribute.
pub enum Attr {
    Int(&'static str, i64),
    Float(&'static str, f32),
    Ints(&'static str, Vec<i64>),
}

impl Attr {
    fn proto(self) -> AttributeProto {
        match self {
            Attr::Int(name, i) => {
                AttributeProto { name: name.into(), r#type: attribute_type::INT, i, ..Default::default() }
            }
            Attr::Float(name, f) => {
                AttributeProto { name: name.into(), r#type: attribute_type::FLOAT, f, ..Default::default() }
            }
            Attr::Ints(name, ints) => {
                AttributeProto { name: name.into(), r#type: attribute_type::INTS, ints, ..Default::default() }
            }
        }
    }
}

/// Collects a graph's nodes and constants in the order they are added (which is topological,
/// since a node can only name values that exist).
#[derive(Default)]
pub struct GraphBuilder {
    nodes: Vec<NodeProto>,
    initializers: Vec<TensorProto>,
    inputs: Vec<ValueInfoProto>,
    outputs: Vec<ValueInfoProto>,
    counter: usize,
}

fn value_info(name: &str, elem_type: i32, dims: &[Dim], doc: &str) -> ValueInfoProto {
    let dim = dims
        .iter()
        .map(|d| Dimension {
            value: Some(match d {
                Dim::Fixed(n) => DimensionValue::DimValue(*n as i64),
                Dim::Batch => DimensionValue::DimParam(BATCH.into()),
            }),
        })
        .collect();
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            tensor_type: Some(TypeProtoTensor { elem_type, shape: Some(TensorShapeProto { dim }) }),
        }),
        doc_string: doc.into(),
    }
}

impl GraphBuilder {
    /// A float32 graph input.
    pub fn input(&mut self, name: &str, dims: &[Dim], doc: &str) -> String {
        self.inputs.push(value_info(name, data_type::FLOAT, dims, doc));
        name.into()
    }

    /// Names `value` as a graph output (through an Identity node, so that any value can be
    /// one and output names stay fixed whatever computes them).
    pub fn output(&mut self, value: &str, name: &str, elem_type: i32, dims: &[Dim], doc: &str) {
        self.nodes.push(NodeProto {
            input: vec![value.into()],
            output: vec![name.into()],
            name: format!("{name}_out"),
            op_type: "Identity".into(),
            ..Default::default()
        });
        self.outputs.push(value_info(name, elem_type, dims, doc));
    }

    /// A float32 constant.
    pub fn f32s(&mut self, name: &str, dims: &[usize], data: &[f32]) -> String {
        debug_assert_eq!(dims.iter().product::<usize>(), data.len());
        let raw_data = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.constant(name, dims, data_type::FLOAT, raw_data)
    }

    /// A float32 scalar constant.
    pub fn scalar(&mut self, name: &str, v: f32) -> String {
        self.f32s(name, &[], &[v])
    }

    /// An int64 constant (shapes, axes, indices).
    pub fn i64s(&mut self, name: &str, data: &[i64]) -> String {
        let raw_data = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.constant(name, &[data.len()], data_type::INT64, raw_data)
    }

    /// Whether a constant of this name exists (constants shared between nodes).
    pub fn has_constant(&self, name: &str) -> bool {
        self.initializers.iter().any(|t| t.name == name)
    }

    fn constant(&mut self, name: &str, dims: &[usize], data_type: i32, raw_data: Vec<u8>) -> String {
        debug_assert!(self.initializers.iter().all(|t| t.name != name), "constant {name} twice");
        self.initializers.push(TensorProto {
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type,
            name: name.into(),
            raw_data,
        });
        name.into()
    }

    /// Adds a node with one output, named after `hint` and a counter; returns that name.
    pub fn node(&mut self, op_type: &str, inputs: &[&str], attrs: Vec<Attr>, hint: &str) -> String {
        self.counter += 1;
        let out = format!("{hint}_{}", self.counter);
        self.nodes.push(NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![out.clone()],
            name: format!("{op_type}_{}", self.counter),
            op_type: op_type.into(),
            attribute: attrs.into_iter().map(Attr::proto).collect(),
            ..Default::default()
        });
        out
    }

    /// The model around the graph, with `metadata` as its `metadata_props`.
    pub fn finish(self, name: &str, doc: &str, metadata: Vec<(String, String)>) -> ModelProto {
        ModelProto {
            ir_version: IR_VERSION,
            opset_import: vec![OperatorSetIdProto { domain: String::new(), version: OPSET }],
            producer_name: "protosac-inspector".into(),
            producer_version: env!("CARGO_PKG_VERSION").into(),
            domain: String::new(),
            model_version: 1,
            doc_string: doc.into(),
            graph: Some(GraphProto {
                node: self.nodes,
                name: name.into(),
                initializer: self.initializers,
                doc_string: String::new(),
                input: self.inputs,
                output: self.outputs,
            }),
            metadata_props: metadata
                .into_iter()
                .map(|(key, value)| StringStringEntryProto { key, value })
                .collect(),
        }
    }
}
