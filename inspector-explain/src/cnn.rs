//! Image observations: the CNN encoder's forward pass without libtorch (its description,
//! [`ImageEncoderSpec`], is the schema's; inspector-core trains the same network in tch).
//! SB3's `NatureCNN` over the raw H × W × C frames the env returns, transposed and scaled
//! inside the network, so a prototype's source state *is* its image. Layers, tensor names and
//! a NumPy recipe: docs/checkpoint-format.md, "Image observations".

pub use crate::config::image_encoder::{ConvSpec, ImageEncoderSpec};
use crate::config::Activation;
use crate::error::{ExplainError, Result};
use crate::model::dense::{dot, Dense};
use crate::model_file::ModelFile;

/// One convolution's weights, kept as `[out, in·k·k]` rows (PyTorch's layout flattened).
#[derive(Clone, Debug)]
struct Conv {
    spec: ConvSpec,
    in_channels: usize,
    weight: Vec<f32>,
    bias: Vec<f32>,
}

/// One convolution as (spec, input channels, weight `[out, in, k, k]` row-major, bias).
pub type ConvLayer<'a> = (&'a ConvSpec, usize, &'a [f32], &'a [f32]);

/// `cnn(obs)` for image observations, the observation itself otherwise.
pub fn features<'a>(cnn: Option<&Cnn>, obs: &'a [f32]) -> std::borrow::Cow<'a, [f32]> {
    match cnn {
        Some(c) => std::borrow::Cow::Owned(c.forward(obs)),
        None => std::borrow::Cow::Borrowed(obs),
    }
}

/// A loaded CNN encoder.
#[derive(Clone, Debug)]
pub struct Cnn {
    pub spec: ImageEncoderSpec,
    convs: Vec<Conv>,
    linear: Dense,
}

impl Cnn {
    /// Reads `{prefix}.cnn.*` and `{prefix}.linear.0.*` for `spec`.
    pub fn read(file: &mut ModelFile, prefix: &str, spec: &ImageEncoderSpec) -> Result<Self> {
        spec.validate().map_err(|m| ExplainError::checkpoint(&file.path, m))?;
        let mut convs = Vec::new();
        let mut in_channels = spec.channels;
        for (k, c) in spec.conv.iter().enumerate() {
            let name = format!("{prefix}.cnn.{}", 2 * k);
            let weight =
                file.take(&format!("{name}.weight"), &[c.out_channels, in_channels, c.kernel, c.kernel])?;
            let bias = file.take(&format!("{name}.bias"), &[c.out_channels])?;
            convs.push(Conv { spec: c.clone(), in_channels, weight, bias });
            in_channels = c.out_channels;
        }
        let flat = spec.flat_dim();
        let linear = Dense {
            n_in: flat,
            n_out: spec.features_dim,
            weight: file.take(&format!("{prefix}.linear.0.weight"), &[spec.features_dim, flat])?,
            bias: file.take(&format!("{prefix}.linear.0.bias"), &[spec.features_dim])?,
            activation: Activation::Relu,
        };
        Ok(Self { spec: spec.clone(), convs, linear })
    }

    /// The convolutions in order, then the linear layer: for exporters that rebuild this
    /// network (onnx/).
    pub fn layers(&self) -> (Vec<ConvLayer<'_>>, &Dense) {
        let convs = self.convs.iter().map(|c| (&c.spec, c.in_channels, &c.weight[..], &c.bias[..])).collect();
        (convs, &self.linear)
    }

    /// The features of one H × W × C frame (0–255 values, row-major).
    pub fn forward(&self, obs: &[f32]) -> Vec<f32> {
        let s = &self.spec;
        debug_assert_eq!(obs.len(), s.obs_dim());
        // HWC → CHW, scaled.
        let (mut h, mut w) = (s.height, s.width);
        let mut x = vec![0f32; obs.len()];
        for (p, px) in obs.chunks_exact(s.channels).enumerate() {
            for (c, v) in px.iter().enumerate() {
                x[c * h * w + p] = v * s.scale;
            }
        }
        let mut patch = Vec::new();
        for conv in &self.convs {
            let (k, st, cin) = (conv.spec.kernel, conv.spec.stride, conv.in_channels);
            let (oh, ow) = ((h - k) / st + 1, (w - k) / st + 1);
            let mut y = vec![0f32; conv.spec.out_channels * oh * ow];
            let row = cin * k * k;
            patch.resize(row, 0.0);
            for oy in 0..oh {
                for ox in 0..ow {
                    // The receptive field in the weights' (in, ky, kx) order.
                    let mut j = 0;
                    for c in 0..cin {
                        for ky in 0..k {
                            let start = c * h * w + (oy * st + ky) * w + ox * st;
                            patch[j..j + k].copy_from_slice(&x[start..start + k]);
                            j += k;
                        }
                    }
                    let p = oy * ow + ox;
                    for (o, (wr, b)) in conv.weight.chunks_exact(row).zip(&conv.bias).enumerate() {
                        y[o * oh * ow + p] = (b + dot(wr, &patch)).max(0.0);
                    }
                }
            }
            x = y;
            (h, w) = (oh, ow);
        }
        let mut out = vec![0f32; self.linear.n_out];
        self.linear.forward(&x, &mut out);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use inspector_envs::BoxSpace;

    #[test]
    fn detects_carracing_frames_and_not_vectors() {
        let px = |n: usize| BoxSpace::new(vec![0.0; n], vec![255.0; n]);
        let spec = ImageEncoderSpec::detect(&[96, 96, 3], &px(96 * 96 * 3)).expect("an image");
        // SB3's NatureCNN on 96 × 96: 23 × 23 × 32, 10 × 10 × 64, 8 × 8 × 64.
        assert_eq!(spec.conv_shapes(), vec![(32, 23, 23), (64, 10, 10), (64, 8, 8)]);
        assert_eq!(spec.flat_dim(), 4096);
        assert!(ImageEncoderSpec::detect(&[3], &px(3)).is_none());
        assert!(ImageEncoderSpec::detect(&[96, 96, 3], &BoxSpace::new(vec![-1.0; 27648], vec![1.0; 27648]))
            .is_none());
        // Too small for NatureCNN's kernels.
        assert!(ImageEncoderSpec::detect(&[16, 16, 1], &px(256)).is_none());
    }

    #[test]
    fn convolution_matches_a_direct_sum() {
        // 1 channel 5 × 5 → 2 channels 3 × 3 (k 3, stride 1) → linear 18 → 2.
        let spec = ImageEncoderSpec {
            height: 5,
            width: 5,
            channels: 1,
            scale: 0.5,
            conv: vec![ConvSpec { out_channels: 2, kernel: 3, stride: 1 }],
            features_dim: 2,
        };
        let weight: Vec<f32> = (0..18).map(|i| (i as f32 - 9.0) * 0.1).collect();
        let obs: Vec<f32> = (0..25).map(|i| ((i * 7) % 11) as f32).collect();
        let lin_w: Vec<f32> = (0..36).map(|i| ((i % 5) as f32 - 2.0) * 0.05).collect();
        let cnn = Cnn {
            spec: spec.clone(),
            convs: vec![Conv {
                spec: spec.conv[0].clone(),
                in_channels: 1,
                weight: weight.clone(),
                bias: vec![0.1, -0.2],
            }],
            linear: Dense {
                n_in: 18,
                n_out: 2,
                weight: lin_w.clone(),
                bias: vec![0.0, 0.3],
                activation: Activation::Relu,
            },
        };
        let mut conv = [0f32; 18];
        for o in 0..2 {
            for y in 0..3 {
                for x in 0..3 {
                    let mut s = [0.1, -0.2][o];
                    for ky in 0..3 {
                        for kx in 0..3 {
                            s += weight[o * 9 + ky * 3 + kx] * obs[(y + ky) * 5 + x + kx] * 0.5;
                        }
                    }
                    conv[o * 9 + y * 3 + x] = s.max(0.0);
                }
            }
        }
        let want: Vec<f32> = (0..2)
            .map(|o| ([0.0, 0.3][o] + (0..18).map(|i| lin_w[o * 18 + i] * conv[i]).sum::<f32>()).max(0.0))
            .collect();
        let got = cnn.forward(&obs);
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-5, "{got:?} vs {want:?}");
        }
    }
}
