//! The explanation JSON written straight from the breakdown's arrays, for the server's hot
//! path: the same document as serialising [`crate::Explanation`] with serde (a test holds them
//! equal), without building the intermediate structs, and with each prototype's state-free
//! fields (τ, μ, σ, action mode, W's column) rendered once when the model is loaded. At ~300 numbers per
//! answer, number formatting and allocation are most of an explanation's cost.

use crate::breakdown::{explain, proto_breakdown, static_term, HeadKind};
use crate::error::Result;
use crate::model::{Model, Net};

/// A model's pre-rendered pieces of explanation JSON.
pub struct JsonExplainer {
    /// `"model":"<id>"` (escaped).
    model_field: String,
    /// Per prototype: `"tau":…,"mu":[…],"sigma":[…],"action_mode":[…]`.
    static_fields: Vec<String>,
}

fn push_f32(out: &mut Vec<u8>, v: f32) {
    serde_json::to_writer(&mut *out, &v).expect("writing to a Vec cannot fail");
}

fn push_list(out: &mut Vec<u8>, vs: impl IntoIterator<Item = f32>) {
    out.push(b'[');
    for (k, v) in vs.into_iter().enumerate() {
        if k > 0 {
            out.push(b',');
        }
        push_f32(out, v);
    }
    out.push(b']');
}

fn push_key(out: &mut Vec<u8>, key: &str) {
    out.push(b'"');
    out.extend_from_slice(key.as_bytes());
    out.extend_from_slice(b"\":");
}

fn push_opt_list(out: &mut Vec<u8>, vs: Option<&[f32]>) {
    match vs {
        Some(vs) => push_list(out, vs.iter().copied()),
        None => out.extend_from_slice(b"null"),
    }
}

fn push_json(out: &mut Vec<u8>, v: &impl serde::Serialize) {
    serde_json::to_writer(&mut *out, v).expect("writing to a Vec cannot fail");
}

impl JsonExplainer {
    pub fn new(model: &Model, model_id: &str) -> Self {
        let model_field = format!("\"model\":{}", serde_json::Value::String(model_id.to_string()));
        let static_fields = match &model.net {
            Net::Sac(_) => Vec::new(),
            Net::Proto(net) => (0..net.n)
                .map(|i| {
                    let (tau, mu, sigma, mode, column) = static_term(model, net, i);
                    let mut out = Vec::new();
                    push_key(&mut out, "tau");
                    push_json(&mut out, &tau);
                    for (key, v) in [
                        ("mu", &mu),
                        ("sigma", &sigma),
                        ("action_mode", &mode),
                        ("prediction_weight", &column),
                    ] {
                        out.push(b',');
                        push_key(&mut out, key);
                        push_opt_list(&mut out, v.as_deref());
                    }
                    String::from_utf8(out).expect("JSON is UTF-8")
                })
                .collect(),
        };
        Self { model_field, static_fields }
    }

    /// Appends the explanation of `state` (checked) to `out`.
    pub fn write(
        &self,
        model: &Model,
        model_id: &str,
        state: &[f32],
        top: Option<usize>,
        out: &mut Vec<u8>,
    ) -> Result<()> {
        model.check_state(state)?;
        let Net::Proto(net) = &model.net else {
            let e = explain(model, model_id, state, top)?;
            serde_json::to_writer(&mut *out, &e).expect("writing to a Vec cannot fail");
            return Ok(());
        };
        let b = proto_breakdown(net, state)?;
        let space = &model.info.action_space;
        out.push(b'{');
        out.extend_from_slice(self.model_field.as_bytes());
        out.push(b',');
        push_key(out, "state");
        push_list(out, state.iter().copied());
        out.push(b',');
        push_key(out, "latent");
        push_list(out, b.latent.iter().copied());
        out.push(b',');
        push_key(out, "action");
        push_list(out, space.unscale(&b.action));
        out.push(b',');
        push_key(out, "mean");
        push_list(out, b.output.mean.iter().copied());
        out.push(b',');
        push_key(out, "std");
        push_opt_list(out, b.std.as_deref());
        out.push(b',');
        push_key(out, "distribution");
        push_json(out, &net.distribution());
        out.push(b',');
        push_key(out, "head");
        push_json(out, &HeadKind::of(net));
        out.push(b',');
        push_key(out, "most_active");
        out.extend_from_slice(b.most_active.to_string().as_bytes());
        out.push(b',');
        push_key(out, "action_without_most_active");
        push_list(out, space.unscale(&b.without_most_active));
        out.push(b',');
        push_key(out, "deviation");
        push_f32(out, b.deviation);
        out.push(b',');
        push_key(out, "n_prototypes");
        out.extend_from_slice(net.n.to_string().as_bytes());
        out.push(b',');
        push_key(out, "prototypes");
        out.push(b'[');
        for (k, &i) in b.order.iter().take(top.unwrap_or(net.n)).enumerate() {
            if k > 0 {
                out.push(b',');
            }
            out.extend_from_slice(b"{\"index\":");
            out.extend_from_slice(i.to_string().as_bytes());
            out.push(b',');
            push_key(out, "distance");
            push_f32(out, b.similarities.distance[i]);
            out.push(b',');
            push_key(out, "similarity");
            push_f32(out, b.similarities.similarity[i]);
            out.push(b',');
            push_key(out, "weight");
            push_f32(out, b.output.weights[i]);
            out.push(b',');
            push_key(out, "contribution");
            push_list(out, net.contribution(i, &b.similarities, &b.output));
            out.push(b',');
            out.extend_from_slice(self.static_fields[i].as_bytes());
            out.push(b'}');
        }
        out.extend_from_slice(b"]}");
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    #[test]
    fn writes_the_same_document_as_serde() {
        let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/models");
        for file in ["pendulum-protosac-seed0.safetensors", "pendulum-sac-seed0.safetensors"] {
            let model = Model::load(&dir.join(file)).unwrap();
            let id = "run:a \"quoted\" id";
            let fast = JsonExplainer::new(&model, id);
            for (k, s) in [[1.0f32, 0.0, 0.0], [0.3, -0.95, 2.5], [-0.2, 0.98, -7.9]].iter().enumerate() {
                for top in [None, Some(1), Some(5)] {
                    let mut out = Vec::new();
                    fast.write(&model, id, s, top, &mut out).unwrap();
                    let got: serde_json::Value = serde_json::from_slice(&out).unwrap();
                    let want: serde_json::Value = serde_json::from_str(
                        &serde_json::to_string(&explain(&model, id, s, top).unwrap()).unwrap(),
                    )
                    .unwrap();
                    assert_eq!(got, want, "{file} state {k} top {top:?}");
                }
            }
            assert!(fast.write(&model, id, &[1.0, 0.0], None, &mut Vec::new()).is_err());
        }
    }
}
