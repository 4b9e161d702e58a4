//! Dense layers for the torch-free forward: y = act(W x + b) with `torch.nn.Linear`'s [out, in]
//! layout, a run-time AVX2 path, and MLPs of them.

use crate::error::Result;
use crate::model_file::ModelFile;

/// The LayerNorm epsilon of f_s's output activation (PyTorch's default).
pub const LAYERNORM_EPS: f32 = 1e-5;
pub use crate::config::Activation;

/// y = act(W x + b), W stored `[out, in]` as in `torch.nn.Linear`.
#[derive(Clone, Debug)]
pub struct Dense {
    pub n_in: usize,
    pub n_out: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
    pub activation: Activation,
}

impl Dense {
    pub(crate) fn read(
        file: &mut ModelFile,
        prefix: &str,
        n_in: usize,
        n_out: usize,
        activation: Activation,
    ) -> Result<Self> {
        let weight = file.take(&format!("{prefix}.weight"), &[n_out, n_in])?;
        let bias = file.take(&format!("{prefix}.bias"), &[n_out])?;
        Ok(Self { n_in, n_out, weight, bias, activation })
    }

    /// Writes act(W x + b) into `y` (`y.len() == n_out`).
    pub fn forward(&self, x: &[f32], y: &mut [f32]) {
        debug_assert_eq!(x.len(), self.n_in);
        matvec(&self.weight, &self.bias, self.n_in, x, y);
        match self.activation {
            Activation::Identity => {}
            Activation::Relu => y.iter_mut().for_each(|v| *v = v.max(0.0)),
            Activation::LayerNormTanh => {
                let n = y.len() as f32;
                let mean = y.iter().sum::<f32>() / n;
                let var = y.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
                let inv = 1.0 / (var + LAYERNORM_EPS).sqrt();
                y.iter_mut().for_each(|v| *v = ((*v - mean) * inv).tanh());
            }
        }
    }
}

/// y = W x + b for W `[out, in]` row-major: with AVX2 where the CPU has it (decided once, at
/// run time; the build targets baseline x86-64), else with SSE2.
fn matvec(weight: &[f32], bias: &[f32], n_in: usize, x: &[f32], y: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            return unsafe { matvec_avx2(weight, bias, n_in, x, y) };
        }
    }
    matvec_portable(weight, bias, n_in, x, y)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn matvec_avx2(weight: &[f32], bias: &[f32], n_in: usize, x: &[f32], y: &mut [f32]) {
    matvec_portable(weight, bias, n_in, x, y)
}

#[inline(always)]
fn matvec_portable(weight: &[f32], bias: &[f32], n_in: usize, x: &[f32], y: &mut [f32]) {
    for (o, (row, b)) in weight.chunks_exact(n_in).zip(bias).enumerate() {
        y[o] = b + dot(row, x);
    }
}

/// Σ a_i b_i with eight independent accumulators, so the compiler vectorises it.
#[inline(always)]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for j in 0..8 {
            acc[j] += x[j] * y[j];
        }
    }
    let mut s = (acc[0] + acc[4]) + (acc[1] + acc[5]) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

/// Layers applied in order.
#[derive(Clone, Debug)]
pub struct Mlp {
    pub layers: Vec<Dense>,
}

impl Mlp {
    pub fn output_dim(&self) -> usize {
        self.layers.last().map(|l| l.n_out).unwrap_or(0)
    }

    pub fn forward(&self, x: &[f32]) -> Vec<f32> {
        let mut cur = x.to_vec();
        for l in &self.layers {
            let mut next = vec![0f32; l.n_out];
            l.forward(&cur, &mut next);
            cur = next;
        }
        cur
    }
}
