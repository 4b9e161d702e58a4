//! Broken variants of the ProtoSAC fixture checkpoint, shared by the cli and server test binaries
//! (each includes this file with `#[path]`): NaN/inf in a tensor the forward reads, and configs
//! that do not fit (an unknown env id, an observation size that is not the env's, low/high of
//! different lengths, `sim_eps` ≤ 0). Both the server's loader and `protosac explain/eval/report`
//! must refuse each with the message listed beside it (issue 19, part 3).

// Each test binary uses its part of this file.
#![allow(dead_code)]

use serde_json::Value;
use std::path::PathBuf;

/// The fixture every variant is made from.
pub const PROTO: &str = "pendulum-protosac-seed0";

/// tests/fixtures/models/PROTO.safetensors.
pub fn proto_fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/fixtures/models")
        .join(format!("{PROTO}.safetensors"))
}

/// A safetensors file's header (JSON) and data.
fn split(bytes: &[u8]) -> (Value, Vec<u8>) {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    (serde_json::from_slice(&bytes[8..8 + n]).unwrap(), bytes[8 + n..].to_vec())
}

fn join(header: &Value, data: &[u8]) -> Vec<u8> {
    let h = serde_json::to_vec(header).unwrap();
    let mut out = (h.len() as u64).to_le_bytes().to_vec();
    out.extend(h);
    out.extend(data);
    out
}

/// The ProtoSAC fixture with `edit` applied to its config.
pub fn with_config(edit: impl Fn(&mut Value)) -> Vec<u8> {
    let (mut header, data) = split(&std::fs::read(proto_fixture()).unwrap());
    let mut config: Value = serde_json::from_str(header["__metadata__"]["config"].as_str().unwrap()).unwrap();
    edit(&mut config);
    header["__metadata__"]["config"] = Value::String(config.to_string());
    join(&header, &data)
}

/// The ProtoSAC fixture with element 0 of tensor `name` set to `value`.
pub fn with_value(name: &str, value: f32) -> Vec<u8> {
    let (header, mut data) = split(&std::fs::read(proto_fixture()).unwrap());
    let start =
        header[name]["data_offsets"][0].as_u64().unwrap_or_else(|| panic!("no tensor {name}")) as usize;
    data[start..start + 4].copy_from_slice(&value.to_le_bytes());
    join(&header, &data)
}

/// Every broken variant: (file stem, bytes, what the refusal must say).
pub fn broken() -> Vec<(&'static str, Vec<u8>, &'static str)> {
    vec![
        ("nan-tau", with_value("actor.tau", f32::NAN), "actor.tau"),
        ("inf-encoder", with_value("encoder.0.weight", f32::INFINITY), "encoder.0.weight"),
        ("nan-prototypes", with_value("actor.prototypes", f32::NAN), "actor.prototypes"),
        (
            "unknown-env",
            with_config(|c| c["env_id"] = "NoSuchEnv-v0".into()),
            "unknown env id `NoSuchEnv-v0`",
        ),
        (
            "obs-size",
            with_config(|c| {
                c["env_id"] = "MountainCarContinuous-v0".into();
            }),
            "MountainCarContinuous-v0 has 2 observation",
        ),
        (
            "low-high",
            with_config(|c| {
                c["observation_space"]["low"].as_array_mut().unwrap().pop();
            }),
            "low bounds",
        ),
        ("sim-eps-zero", with_config(|c| c["sim_eps"] = 0.0.into()), "sim_eps is 0"),
        ("sim-eps-negative", with_config(|c| c["sim_eps"] = (-1e-4).into()), "sim_eps is -0.0001"),
    ]
}
