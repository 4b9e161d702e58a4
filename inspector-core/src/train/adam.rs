//! Adam for one scalar parameter, exactly as `torch.optim.Adam` computes it (β = (0.9, 0.999),
//! ε = 1e-8, no weight decay). SAC's log α is a single number whose gradient has a closed form
//! (−mean(log π + target entropy)), so it needs no autograd graph nor tensor optimiser.

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ScalarAdam {
    pub value: f64,
    pub lr: f64,
    exp_avg: f64,
    exp_avg_sq: f64,
    step: u64,
}

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const EPS: f64 = 1e-8;

impl ScalarAdam {
    pub fn new(value: f64, lr: f64) -> Self {
        Self { value, lr, exp_avg: 0.0, exp_avg_sq: 0.0, step: 0 }
    }

    /// One step with gradient `grad` (torch's `_single_tensor_adam`).
    pub fn step(&mut self, grad: f64) {
        self.step += 1;
        self.exp_avg = BETA1 * self.exp_avg + (1.0 - BETA1) * grad;
        self.exp_avg_sq = BETA2 * self.exp_avg_sq + (1.0 - BETA2) * grad * grad;
        let bias_correction1 = 1.0 - BETA1.powi(self.step as i32);
        let bias_correction2 = 1.0 - BETA2.powi(self.step as i32);
        let denom = self.exp_avg_sq.sqrt() / bias_correction2.sqrt() + EPS;
        self.value -= self.lr / bias_correction1 * self.exp_avg / denom;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_torch_adam() {
        // torch.optim.Adam on a scalar tensor, same grads, compared through tch.
        let p = tch::Tensor::from_slice(&[0.5f64]).set_requires_grad(true);
        let mut opt = tch::COptimizer::adam(0.01, 0.9, 0.999, 0.0, 1e-8, false).unwrap();
        opt.add_parameters(&p, 0).unwrap();
        let mut ours = ScalarAdam::new(0.5, 0.01);
        for k in 0..20 {
            let g = (k as f64 * 0.7).sin() + 0.3;
            opt.zero_grad().unwrap();
            (&p * g).sum(tch::Kind::Double).backward();
            opt.step().unwrap();
            ours.step(g);
        }
        let theirs = p.double_value(&[0]);
        assert!((ours.value - theirs).abs() < 1e-12, "{} vs {theirs}", ours.value);
    }
}
