//! Twin Q-networks (SB3 `ContinuousCritic`, `n_critics = 2`), evaluated together.
//!
//! Both critics have the same shape, so their layers are stacked on a leading axis and run
//! with one `baddbmm` per layer: half the kernel launches and autograd nodes of two separate
//! MLPs, same math. Checkpoints store them unstacked under SB3's names `critic.qf{i}.{k}.*`
//! with PyTorch's `[out, in]` weight layout.

use super::dense_stack::{Dense, DenseStack};
use crate::checkpoint::TensorMap;
use crate::error::Result;
use tch::nn::{self, Init};
use tch::Tensor;

#[derive(Debug)]
pub struct TwinCritic {
    /// Per layer: weights [n, in, out] and biases [n, 1, out].
    pub weights: Vec<Tensor>,
    pub biases: Vec<Tensor>,
    pub n_critics: i64,
}

impl TwinCritic {
    /// Q_i(x) = MLP_i(x) for an input x (SAC: [obs, action]) of width `input`.
    pub fn new(path: &nn::Path, input: i64, net_arch: &[i64], n_critics: i64) -> Self {
        let mut sizes = net_arch.to_vec();
        sizes.push(1);
        let mut fan_in = input;
        let (mut weights, mut biases) = (Vec::new(), Vec::new());
        for (k, &h) in sizes.iter().enumerate() {
            // PyTorch nn.Linear init, per critic.
            let bound = 1.0 / (fan_in as f64).sqrt();
            let init = Init::Uniform { lo: -bound, up: bound };
            weights.push(path.var(&format!("w{k}"), &[n_critics, fan_in, h], init));
            biases.push(path.var(&format!("b{k}"), &[n_critics, 1, h], init));
            fan_in = h;
        }
        Self { weights, biases, n_critics }
    }

    /// Q-values of every critic: [n_critics, B, 1].
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let b = x.size()[0];
        let mut h = x.unsqueeze(0).expand([self.n_critics, b, x.size()[1]], false);
        let last = self.weights.len() - 1;
        for (k, (w, bias)) in self.weights.iter().zip(&self.biases).enumerate() {
            h = bias.baddbmm(&h, w, 1.0, 1.0);
            if k < last {
                h = h.relu();
            }
        }
        h
    }

    /// min_i Q_i(x): [B, 1].
    pub fn min_q(&self, x: &Tensor) -> Tensor {
        self.forward(x).amin(0, false)
    }

    /// Critic `i` as a [`DenseStack`] over views of the stacked parameters (hand-differentiated
    /// update).
    pub fn member(&self, i: i64) -> DenseStack {
        Self::member_of(&self.weights, &self.biases, i)
    }

    /// Member `i` of stacked weights [n, in, out] and biases [n, 1, out]: the parameters, or
    /// gradient views laid out as [`Self::parameters`] (weights, then biases).
    pub fn member_of(weights: &[Tensor], biases: &[Tensor], i: i64) -> DenseStack {
        DenseStack {
            layers: weights
                .iter()
                .zip(biases)
                .map(|(w, b)| Dense { w: w.detach().get(i), b: b.detach().get(i) })
                .collect(),
        }
    }

    pub fn parameters(&self) -> impl Iterator<Item = &Tensor> {
        self.weights.iter().chain(&self.biases)
    }

    /// A copy that tracks no gradients (the target network).
    pub fn detached_copy(&self) -> TwinCritic {
        TwinCritic {
            weights: self.weights.iter().map(|w| w.detach().copy()).collect(),
            biases: self.biases.iter().map(|b| b.detach().copy()).collect(),
            n_critics: self.n_critics,
        }
    }

    /// Tensors under SB3's names: `{prefix}.qf{i}.{2k}.weight` [out, in] and `.bias` [out].
    pub fn state_dict(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        for i in 0..self.n_critics {
            for (k, (w, b)) in self.weights.iter().zip(&self.biases).enumerate() {
                let name = format!("{prefix}.qf{i}.{}", 2 * k);
                out.push((format!("{name}.weight"), w.get(i).detach().tr().contiguous()));
                out.push((format!("{name}.bias"), b.get(i).detach().squeeze_dim(0).contiguous()));
            }
        }
        out
    }

    pub fn load_state_dict(&mut self, t: &TensorMap, prefix: &str) -> Result<()> {
        tch::no_grad(|| -> Result<()> {
            for (k, (w, b)) in self.weights.iter_mut().zip(self.biases.iter_mut()).enumerate() {
                let mut ws = Vec::new();
                let mut bs = Vec::new();
                for i in 0..self.n_critics {
                    let name = format!("{prefix}.qf{i}.{}", 2 * k);
                    ws.push(t.get(&format!("{name}.weight"))?.tr());
                    bs.push(t.get(&format!("{name}.bias"))?.unsqueeze(0));
                }
                crate::checkpoint::copy_checked(
                    &format!("{prefix} layer {k} weights"),
                    &Tensor::stack(&ws, 0),
                    w,
                )?;
                crate::checkpoint::copy_checked(
                    &format!("{prefix} layer {k} biases"),
                    &Tensor::stack(&bs, 0),
                    b,
                )?;
            }
            Ok(())
        })
    }
}
