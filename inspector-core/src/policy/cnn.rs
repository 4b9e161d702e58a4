//! The CNN encoder of image observations in tch (SB3's `NatureCNN` as a
//! `features_extractor`), described by [`ImageEncoderSpec`]; `inspector_core::explain::cnn`
//! runs the same network without libtorch (a test holds the two equal).
//!
//! It takes observations exactly as the env gives them — flattened H × W × C frames of 0–255
//! values, so the replay buffer and prototype source states hold raw frames — and transposes
//! and scales them itself.

use super::mlp::Linear;
use crate::checkpoint::TensorMap;
use crate::error::Result;
pub use crate::explain::cnn::{ConvSpec, ImageEncoderSpec};
use tch::nn::{self, Init};
use tch::Tensor;

/// Convolutions (ReLU after each), flatten, linear + ReLU.
#[derive(Debug)]
pub struct ImageEncoder {
    pub spec: ImageEncoderSpec,
    /// Per convolution: weight [out, in, k, k], bias [out].
    convs: Vec<(Tensor, Tensor)>,
    linear: Linear,
}

impl ImageEncoder {
    /// PyTorch's `nn.Conv2d` / `nn.Linear` initialisation: U(±1/√fan_in) for weights and biases.
    pub fn new(path: &nn::Path, spec: &ImageEncoderSpec) -> Self {
        let cnn = path / "cnn";
        let mut in_channels = spec.channels as i64;
        let convs = spec
            .conv
            .iter()
            .enumerate()
            .map(|(k, c)| {
                let (out, ks) = (c.out_channels as i64, c.kernel as i64);
                let bound = 1.0 / ((in_channels * ks * ks) as f64).sqrt();
                let init = Init::Uniform { lo: -bound, up: bound };
                let p = &cnn / (2 * k).to_string();
                let w = p.var("weight", &[out, in_channels, ks, ks], init);
                let b = p.var("bias", &[out], init);
                in_channels = out;
                (w, b)
            })
            .collect();
        let linear = Linear::new(&(path / "linear"), "0", spec.flat_dim() as i64, spec.features_dim as i64);
        Self { spec: spec.clone(), convs, linear }
    }

    /// Features [B, features_dim] of observations [B, H·W·C].
    pub fn forward(&self, obs: &Tensor) -> Tensor {
        let s = &self.spec;
        let b = obs.size()[0];
        let mut x = obs.view([b, s.height as i64, s.width as i64, s.channels as i64]).permute([0, 3, 1, 2])
            * s.scale as f64;
        for ((w, bias), c) in self.convs.iter().zip(&s.conv) {
            let st = c.stride as i64;
            x = x.conv2d(w, Some(bias), [st, st], [0, 0], [1, 1], 1).relu();
        }
        self.linear.forward(&x.flatten(1, -1)).relu()
    }

    /// Every trainable tensor, in a fixed order.
    pub fn parameters(&self) -> Vec<Tensor> {
        let mut v: Vec<Tensor> =
            self.convs.iter().flat_map(|(w, b)| [w.shallow_clone(), b.shallow_clone()]).collect();
        v.push(self.linear.weight.shallow_clone());
        v.push(self.linear.bias.shallow_clone());
        v
    }

    /// `{prefix}.cnn.{2k}.weight` / `.bias`, `{prefix}.linear.0.weight` / `.bias` (SB3's names).
    pub fn state_dict(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        for (k, (w, b)) in self.convs.iter().enumerate() {
            out.push((format!("{prefix}.cnn.{}.weight", 2 * k), w.detach().copy()));
            out.push((format!("{prefix}.cnn.{}.bias", 2 * k), b.detach().copy()));
        }
        out.push((format!("{prefix}.linear.0.weight"), self.linear.weight.detach().copy()));
        out.push((format!("{prefix}.linear.0.bias"), self.linear.bias.detach().copy()));
        out
    }

    pub fn load_state_dict(&mut self, t: &TensorMap, prefix: &str) -> Result<()> {
        tch::no_grad(|| -> Result<()> {
            for (k, (w, b)) in self.convs.iter_mut().enumerate() {
                t.copy_into(&format!("{prefix}.cnn.{}.weight", 2 * k), w)?;
                t.copy_into(&format!("{prefix}.cnn.{}.bias", 2 * k), b)?;
            }
            t.copy_into(&format!("{prefix}.linear.0.weight"), &mut self.linear.weight)?;
            t.copy_into(&format!("{prefix}.linear.0.bias"), &mut self.linear.bias)
        })
    }

    /// A copy that tracks no gradients (a target network's encoder).
    pub fn detached_copy(&self) -> ImageEncoder {
        ImageEncoder {
            spec: self.spec.clone(),
            convs: self.convs.iter().map(|(w, b)| (w.detach().copy(), b.detach().copy())).collect(),
            linear: Linear {
                weight: self.linear.weight.detach().copy(),
                bias: self.linear.bias.detach().copy(),
            },
        }
    }
}

/// `enc(obs)` for image observations, the observations themselves otherwise.
pub fn features(enc: Option<&ImageEncoder>, obs: &Tensor) -> Tensor {
    match enc {
        Some(e) => e.forward(obs),
        None => obs.shallow_clone(),
    }
}
