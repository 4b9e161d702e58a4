//! Linear layers initialised as PyTorch's `nn.Linear` (weights and biases U(−1/√fan_in,
//! 1/√fan_in)), with state_dict-style names `{k}.weight` [out, in] and `{k}.bias` [out].

use tch::nn::{self, Init};
use tch::Tensor;

/// One `nn.Linear`.
#[derive(Debug)]
pub struct Linear {
    pub weight: Tensor,
    pub bias: Tensor,
}

impl Linear {
    pub fn new(path: &nn::Path, name: &str, fan_in: i64, fan_out: i64) -> Self {
        let bound = 1.0 / (fan_in as f64).sqrt();
        let p = path / name;
        Self {
            weight: p.var("weight", &[fan_out, fan_in], Init::Uniform { lo: -bound, up: bound }),
            bias: p.var("bias", &[fan_out], Init::Uniform { lo: -bound, up: bound }),
        }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        x.linear(&self.weight, Some(&self.bias))
    }

    /// New handles to the same tensors (to move into another thread).
    pub fn handles(&self) -> Self {
        Self { weight: self.weight.shallow_clone(), bias: self.bias.shallow_clone() }
    }
}

/// Linear layers with ReLU between them (and after the last when `relu_last`), named
/// `0, 2, 4, …` as `nn.Sequential(Linear, ReLU, …)` names them.
#[derive(Debug)]
pub struct Mlp {
    pub layers: Vec<Linear>,
    relu_last: bool,
}

impl Mlp {
    pub fn new(path: &nn::Path, input: i64, sizes: &[i64], relu_last: bool) -> Self {
        let mut fan_in = input;
        let layers = sizes
            .iter()
            .enumerate()
            .map(|(k, &h)| {
                let l = Linear::new(path, &(2 * k).to_string(), fan_in, h);
                fan_in = h;
                l
            })
            .collect();
        Self { layers, relu_last }
    }

    /// New handles to the same tensors (to move into another thread).
    pub fn handles(&self) -> Self {
        Self { layers: self.layers.iter().map(Linear::handles).collect(), relu_last: self.relu_last }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        let n = self.layers.len();
        let mut h = x.shallow_clone();
        for (k, l) in self.layers.iter().enumerate() {
            h = l.forward(&h);
            if k + 1 < n || self.relu_last {
                h = h.relu();
            }
        }
        h
    }

    pub fn output_dim(&self) -> i64 {
        self.layers.last().map(|l| l.weight.size()[0]).unwrap_or(0)
    }
}
