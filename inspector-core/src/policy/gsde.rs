//! Generalised state-dependent exploration (gSDE, Raffin et al. 2022) with the semantics of
//! SB3's `StateDependentNoiseDistribution` as SB3's SAC actor builds it: a noise matrix
//! E = std ⊙ ξ kept between resamples, the perturbation φ(s) E of u for detached features φ
//! (SAC: the actor's last hidden layer; ProtoSAC: the latent z). Details (the SB3 options,
//! when E is resampled, the variance, the gradient): docs/protosac.md, "gSDE".

use super::squashed_gaussian::SquashedGaussian;
use tch::{Kind, Tensor};

/// SB3's epsilon added to the gSDE variance.
const VARIANCE_EPS: f64 = 1e-6;

/// ξ of the current noise matrix.
#[derive(Debug)]
pub struct NoiseMatrix {
    pub xi: Tensor,
}

impl NoiseMatrix {
    pub fn new(features: i64, act_dim: i64, device: tch::Device) -> Self {
        Self { xi: Tensor::randn([features, act_dim], (Kind::Float, device)) }
    }

    /// Draws a new noise matrix (SB3 `sample_weights`).
    pub fn resample(&mut self) {
        self.xi = self.xi.randn_like();
    }

    /// (a = tanh(mean + φ E), log π(a)) for means [B, A], features φ [B, F], std [F, A].
    pub fn sample_with_log_prob(&self, mean: &Tensor, features: &Tensor, std: &Tensor) -> (Tensor, Tensor) {
        let phi = features.detach();
        let variance = phi.square().matmul(&std.square());
        let log_std = (variance + VARIANCE_EPS).log() * 0.5;
        let noise = phi.matmul(&(std * &self.xi));
        SquashedGaussian::new(mean.shallow_clone(), log_std).squash_offset_with_log_prob(&noise)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_state_dependent_and_fixed_until_resampled() {
        tch::manual_seed(3);
        let mut m = NoiseMatrix::new(4, 2, tch::Device::Cpu);
        let phi = Tensor::from_slice(&[0.5f32, 1.0, 0.0, 2.0, 0.5, 1.0, 0.0, 2.0]).view([2, 4]);
        let mean = Tensor::zeros([2, 2], (Kind::Float, tch::Device::Cpu));
        let std = Tensor::full([4, 2], 0.3, (Kind::Float, tch::Device::Cpu));
        let (a1, lp1) = m.sample_with_log_prob(&mean, &phi, &std);
        let (a2, _) = m.sample_with_log_prob(&mean, &phi, &std);
        // Same state → same action, within and across calls, until the matrix is resampled.
        assert!(a1.get(0).equal(&a1.get(1)) && a1.equal(&a2));
        m.resample();
        let (a3, _) = m.sample_with_log_prob(&mean, &phi, &std);
        assert!(!a3.equal(&a1));
        // log π against the direct formula: u ~ N(0, φ²·std² + 1e-6), minus the tanh correction.
        let u: Vec<f64> =
            Vec::<f32>::try_from(a1.get(0)).unwrap().iter().map(|&a| (a as f64).atanh()).collect();
        let var: f64 = [0.5f64, 1.0, 0.0, 2.0].iter().map(|p| p * p * 0.09).sum::<f64>() + 1e-6;
        let want: f64 = u
            .iter()
            .map(|u| {
                -u * u / (2.0 * var)
                    - 0.5 * var.ln()
                    - 0.5 * (2.0 * std::f64::consts::PI).ln()
                    - (1.0 - u.tanh().powi(2) + 1e-6).ln()
            })
            .sum();
        assert!((lp1.double_value(&[0]) - want).abs() < 1e-3, "{} vs {want}", lp1.double_value(&[0]));
    }
}
