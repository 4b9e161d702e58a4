//! ProtoSAC's encoders: the state encoder f_s (shared by the ProtoActor and the critics) and
//! the action encoder f_a of the critic (paper Section 4, Figure 1).

use super::cnn::{features, ImageEncoder, ImageEncoderSpec};
use super::dense_stack::{Dense, DenseStack, Trace};
use super::mlp::{Linear, Mlp};
use crate::checkpoint::{copy_checked, LayerSpec, TensorMap};
use crate::error::Result;
use crate::explain::model::Activation;
use tch::{nn, Kind, Tensor};

/// f_s: Linear layers with ReLU after each hidden layer; after the last, `layernorm_tanh`
/// (as the shared encoders of SAC-AE and DrQ): z = tanh((x − mean x) / sqrt(var x + 1e-5)),
/// mean and (biased) variance over the H latent dimensions, no affine parameters.
///
/// Why: eq. 8's similarity log((d + 1)/(d + ε)) only discriminates for distances of order 1
/// (for d ≫ 1 it is ≈ 1/d for every prototype). A critic-trained linear output drifts to norms
/// of ~30 (measured on Pendulum: distances 14–33, P nearly uniform); normalising and bounding z
/// keeps ‖z‖ ≈ √H·0.6 and distances in the range where prototypes can tell states apart.
///
/// For image observations a CNN ([`ImageEncoder`], `{prefix}.features_extractor.*`) comes
/// first and the MLP starts from its features.
#[derive(Debug)]
pub struct StateEncoder {
    pub image: Option<ImageEncoder>,
    pub mlp: Mlp,
}

/// The LayerNorm epsilon of the encoder's output activation (PyTorch's default).
pub const LAYERNORM_EPS: f64 = 1e-5;

/// The output activation of f_s, see [`StateEncoder`].
pub fn layernorm_tanh(x: &Tensor) -> Tensor {
    let h = *x.size().last().expect("rank >= 1");
    x.layer_norm([h], None::<&Tensor>, None::<&Tensor>, LAYERNORM_EPS, false).tanh()
}

/// f_s of vector observations as a [`DenseStack`] with its output activation written out:
/// the forward and backward of the two-thread ProtoSAC update, without autograd.
pub struct EncoderStack {
    pub mlp: DenseStack,
}

/// What [`EncoderStack::backward`] needs of a forward pass.
pub struct EncoderTrace {
    mlp: Trace,
    /// The layer norm's output x̂ (before tanh), its 1/sqrt(var + eps) [B, 1], and z.
    normalised: Tensor,
    rstd: Tensor,
    z: Tensor,
}

impl EncoderStack {
    /// Views of `params`, f_s's (weight, bias) pairs in order (the encoder's own parameters,
    /// or a gradient buffer laid out as they are).
    pub fn new(params: &[Tensor]) -> Self {
        Self { mlp: DenseStack::from_linear_params(params) }
    }

    pub fn handles(&self) -> Self {
        Self { mlp: self.mlp.handles() }
    }

    /// z = [`layernorm_tanh`](MLP(obs)) and the trace for the backward.
    pub fn forward_traced(&self, obs: &Tensor) -> (Tensor, EncoderTrace) {
        let (pre, mlp) = self.mlp.forward_traced(obs);
        let h = *pre.size().last().expect("rank 2");
        // torch's layer_norm is this kernel; it also returns the statistics the backward needs.
        let (normalised, _mean, rstd) =
            pre.native_layer_norm([h], None::<&Tensor>, None::<&Tensor>, LAYERNORM_EPS);
        let z = normalised.tanh();
        (z.shallow_clone(), EncoderTrace { mlp, normalised, rstd, z })
    }

    /// Writes ∂L/∂W and ∂L/∂b of every layer into `grads` from `g_z` = ∂L/∂z: through tanh
    /// (1 − z²), the layer norm without affine parameters,
    /// ∂L/∂x = rstd · (g − mean(g) − x̂ · mean(g ⊙ x̂)) over the H dimensions, and the MLP.
    pub fn backward(&self, trace: &EncoderTrace, g_z: &Tensor, grads: &[Dense]) {
        let g = Tensor::tanh_backward(g_z, &trace.z);
        let mean_g = g.mean_dim(-1, true, Kind::Float);
        let mean_gx = (&g * &trace.normalised).mean_dim(-1, true, Kind::Float);
        let g_pre = (g - mean_g - &trace.normalised * mean_gx) * &trace.rstd;
        self.mlp.backward(&trace.mlp, &g_pre, Some(grads), false, false);
    }
}

impl StateEncoder {
    pub fn new(
        path: &nn::Path,
        obs_dim: i64,
        hidden: &[i64],
        latent_dim: i64,
        image: Option<&ImageEncoderSpec>,
    ) -> Self {
        let mut sizes = hidden.to_vec();
        sizes.push(latent_dim);
        let image = image.map(|spec| ImageEncoder::new(&(path / "features_extractor"), spec));
        let mlp_in = image.as_ref().map(|e| e.spec.features_dim as i64).unwrap_or(obs_dim);
        Self { image, mlp: Mlp::new(path, mlp_in, &sizes, false) }
    }

    pub fn forward(&self, obs: &Tensor) -> Tensor {
        layernorm_tanh(&self.mlp.forward(&features(self.image.as_ref(), obs)))
    }

    /// New handles to the same tensors (to move into another thread); `None` with a CNN.
    pub fn handles(&self) -> Option<Self> {
        self.image.is_none().then(|| Self { image: None, mlp: self.mlp.handles() })
    }

    /// Every trainable tensor: the CNN's (if any), then the MLP's.
    pub fn parameters(&self) -> Vec<Tensor> {
        let mut v = self.image.as_ref().map(|e| e.parameters()).unwrap_or_default();
        v.extend(self.mlp.layers.iter().flat_map(|l| [l.weight.shallow_clone(), l.bias.shallow_clone()]));
        v
    }

    /// The config's description of each layer, in order.
    pub fn spec(&self) -> Vec<LayerSpec> {
        let n = self.mlp.layers.len();
        self.mlp
            .layers
            .iter()
            .enumerate()
            .map(|(k, l)| LayerSpec {
                input: l.weight.size()[1],
                output: l.weight.size()[0],
                activation: if k + 1 < n { Activation::Relu } else { Activation::LayerNormTanh },
            })
            .collect()
    }

    /// `{prefix}.{k}.weight` / `.bias`, k = 0, 1, … in order.
    pub fn state_dict(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut out = match &self.image {
            Some(cnn) => cnn.state_dict(&format!("{prefix}.features_extractor")),
            None => Vec::new(),
        };
        for (k, l) in self.mlp.layers.iter().enumerate() {
            out.push((format!("{prefix}.{k}.weight"), l.weight.detach().copy()));
            out.push((format!("{prefix}.{k}.bias"), l.bias.detach().copy()));
        }
        out
    }

    pub fn load_state_dict(&mut self, t: &TensorMap, prefix: &str) -> Result<()> {
        if let Some(cnn) = &mut self.image {
            cnn.load_state_dict(t, &format!("{prefix}.features_extractor"))?;
        }
        for (k, l) in self.mlp.layers.iter_mut().enumerate() {
            t.copy_into(&format!("{prefix}.{k}.weight"), &mut l.weight)?;
            t.copy_into(&format!("{prefix}.{k}.bias"), &mut l.bias)?;
        }
        Ok(())
    }
}

/// f_a: one Linear layer with ReLU, mapping an action in [-1, 1] to a latent of the width the
/// critic's MLP takes beside z.
#[derive(Debug)]
pub struct ActionEncoder {
    pub layer: Linear,
}

impl ActionEncoder {
    pub fn new(path: &nn::Path, act_dim: i64, latent: i64) -> Self {
        Self { layer: Linear::new(path, "0", act_dim, latent) }
    }

    pub fn forward(&self, a: &Tensor) -> Tensor {
        self.layer.forward(a).relu()
    }

    /// New handles to the same tensors (to move into another thread).
    pub fn handles(&self) -> Self {
        Self { layer: self.layer.handles() }
    }

    pub fn spec(&self) -> LayerSpec {
        LayerSpec {
            input: self.layer.weight.size()[1],
            output: self.layer.weight.size()[0],
            activation: Activation::Relu,
        }
    }

    pub fn state_dict(&self, prefix: &str) -> Vec<(String, Tensor)> {
        vec![
            (format!("{prefix}.0.weight"), self.layer.weight.detach().copy()),
            (format!("{prefix}.0.bias"), self.layer.bias.detach().copy()),
        ]
    }

    pub fn load_state_dict(&mut self, t: &TensorMap, prefix: &str) -> Result<()> {
        let w = t.get(&format!("{prefix}.0.weight"))?;
        copy_checked(&format!("{prefix}.0.weight"), w, &mut self.layer.weight)?;
        t.copy_into(&format!("{prefix}.0.bias"), &mut self.layer.bias)
    }
}
