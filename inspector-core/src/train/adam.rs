//! Adam for one scalar float32 parameter, in the float32 arithmetic `torch.optim.Adam` uses on
//! a float32 tensor (β = (0.9, 0.999), ε = 1e-8, no weight decay; `_single_tensor_adam`, the
//! CPU default). SAC's
//! log α is a single number whose gradient has a closed form (−mean(log π + target entropy)),
//! so it needs no autograd graph nor tensor optimiser. It is float32 as SB3's `log_ent_coef`
//! is, so that a checkpoint holds it and its moments exactly and `--resume` continues the
//! same sequence bit for bit.

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ScalarAdam {
    pub value: f32,
    pub lr: f64,
    pub exp_avg: f32,
    pub exp_avg_sq: f32,
    pub step: u64,
}

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const EPS: f64 = 1e-8;

impl ScalarAdam {
    pub fn new(value: f32, lr: f64) -> Self {
        Self { value, lr, exp_avg: 0.0, exp_avg_sq: 0.0, step: 0 }
    }

    /// One step with gradient `grad`, `_single_tensor_adam`'s ops in float32: the Python floats
    /// (β, the bias corrections, lr) enter each float32 kernel rounded to float32.
    pub fn step(&mut self, grad: f32) {
        self.step += 1;
        // exp_avg.lerp_(grad, 1 − β1): weight < 0.5, so m + w (g − m).
        self.exp_avg += (1.0 - BETA1) as f32 * (grad - self.exp_avg);
        // exp_avg_sq.mul_(β2).addcmul_(grad, grad, value = 1 − β2).
        self.exp_avg_sq = self.exp_avg_sq * BETA2 as f32 + (1.0 - BETA2) as f32 * (grad * grad);
        let bias_correction1 = 1.0 - BETA1.powi(self.step as i32);
        let bias_correction2 = 1.0 - BETA2.powi(self.step as i32);
        let step_size = self.lr / bias_correction1;
        // denom = (exp_avg_sq.sqrt() / bias_correction2_sqrt).add_(eps).
        let denom = self.exp_avg_sq.sqrt() / bias_correction2.sqrt() as f32 + EPS as f32;
        // param.addcdiv_(exp_avg, denom, value = −step_size).
        self.value += (-step_size) as f32 * (self.exp_avg / denom);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// libtorch's Adam (tch's COptimizer, the C++ `torch::optim::Adam`, which updates the first
    /// moment with mul/add where Python's uses lerp) on a float32 scalar, same gradients: equal
    /// to float32 rounding over 200 steps.
    #[test]
    fn matches_torch_adam() {
        let p = tch::Tensor::from_slice(&[0.5f32]).set_requires_grad(true);
        let mut opt = tch::COptimizer::adam(0.01, 0.9, 0.999, 0.0, 1e-8, false).unwrap();
        opt.add_parameters(&p, 0).unwrap();
        let mut ours = ScalarAdam::new(0.5, 0.01);
        for k in 0..200 {
            let g = ((k as f64 * 0.7).sin() + 0.3) as f32;
            opt.zero_grad().unwrap();
            (&p * f64::from(g)).sum(tch::Kind::Float).backward();
            opt.step().unwrap();
            ours.step(g);
            let theirs = p.double_value(&[0]) as f32;
            assert!(
                (ours.value - theirs).abs() <= 4.0 * f32::EPSILON,
                "step {k}: {} vs {theirs}",
                ours.value
            );
        }
    }
}
