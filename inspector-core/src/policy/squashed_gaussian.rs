//! The tanh-squashed diagonal Gaussian of SAC (SB3 `SquashedDiagGaussianDistribution`).
//!
//! u ~ N(mean, std), a = tanh(u), and
//! log π(a) = Σ_j [log N(u_j; mean_j, std_j) − log(1 − a_j² + ε)] with ε = 1e-6 (SB3).
//! Sampling is reparameterised (u = mean + std·ξ), so the Gaussian term equals
//! −ξ²/2 − log std − ½ log 2π exactly and with the same gradients as evaluating N at u.

use tch::Tensor;

/// SB3's epsilon in the tanh log-det correction.
pub const TANH_EPS: f64 = 1e-6;
const HALF_LOG_2PI: f64 = 0.918_938_533_204_672_8;

/// A batch of squashed Gaussians, given by the mean and log std of u (before tanh).
pub struct SquashedGaussian {
    pub mean: Tensor,
    pub log_std: Tensor,
}

impl SquashedGaussian {
    pub fn new(mean: Tensor, log_std: Tensor) -> Self {
        Self { mean, log_std }
    }

    /// The deterministic action tanh(mean).
    pub fn mode(&self) -> Tensor {
        self.mean.tanh()
    }

    /// Draws a = tanh(mean + std·ξ) with ξ ~ N(0, I); returns (a, log π(a)) with log π of
    /// shape [batch].
    pub fn rsample_with_log_prob(&self) -> (Tensor, Tensor) {
        let noise = self.mean.randn_like();
        self.squash_with_log_prob(&noise)
    }

    /// As [`Self::rsample_with_log_prob`] for given standard-normal noise ξ (gSDE supplies its own).
    pub fn squash_with_log_prob(&self, noise: &Tensor) -> (Tensor, Tensor) {
        let u = &self.mean + self.log_std.exp() * noise;
        let action = u.tanh();
        let gaussian = (noise.square() * -0.5 - &self.log_std - HALF_LOG_2PI).sum_dim_intlist(
            -1,
            false,
            tch::Kind::Float,
        );
        (action.shallow_clone(), gaussian - tanh_log_det(&action))
    }

    /// The gradients through [`Self::squash_with_log_prob`], written out for the
    /// hand-differentiated SAC update: given the sample's `noise` ξ and `action` a, and
    /// ∂L/∂a [B, A] and ∂L/∂log π [B], returns (∂L/∂mean, ∂L/∂log std), both [B, A].
    ///
    /// With σ = exp(log std), u = mean + σξ, a = tanh u and
    /// log π = Σ(−ξ²/2 − log σ − ½ log 2π) − Σ log(1 − a² + ε):
    /// ∂L/∂u = (∂L/∂a + ∂L/∂log π · 2a / (1 − a² + ε)) ⊙ (1 − a²),
    /// ∂L/∂mean = ∂L/∂u and ∂L/∂log σ = ∂L/∂u ⊙ σξ − ∂L/∂log π.
    pub fn squash_backward(
        &self,
        noise: &Tensor,
        action: &Tensor,
        g_action: &Tensor,
        g_log_prob: &Tensor,
    ) -> (Tensor, Tensor) {
        let g_log_prob = g_log_prob.unsqueeze(-1);
        let one_minus_a2 = action.square().neg() + 1.0;
        let g_a = g_action + &g_log_prob * (action * 2.0) / (&one_minus_a2 + TANH_EPS);
        let g_u = g_a * one_minus_a2;
        let g_log_std = &g_u * self.log_std.exp() * noise - g_log_prob;
        (g_u, g_log_std)
    }

    /// a = tanh(mean + offset) for a given perturbation of u (gSDE's φ(s)·E), with log π(a).
    pub fn squash_offset_with_log_prob(&self, offset: &Tensor) -> (Tensor, Tensor) {
        let u = &self.mean + offset;
        let action = u.tanh();
        let z = offset / self.log_std.exp();
        let gaussian =
            (z.square() * -0.5 - &self.log_std - HALF_LOG_2PI).sum_dim_intlist(-1, false, tch::Kind::Float);
        (action.shallow_clone(), gaussian - tanh_log_det(&action))
    }

    /// log π(a) for given squashed actions a in (-1, 1) (SB3: inverts tanh with atanh).
    pub fn log_prob(&self, action: &Tensor) -> Tensor {
        // SB3 clamps before atanh to keep it finite at ±1.
        let eps = f32::EPSILON as f64;
        let a = action.clamp(-1.0 + eps, 1.0 - eps);
        let u = a.atanh();
        let z = (&u - &self.mean) / self.log_std.exp();
        let gaussian =
            (z.square() * -0.5 - &self.log_std - HALF_LOG_2PI).sum_dim_intlist(-1, false, tch::Kind::Float);
        gaussian - tanh_log_det(action)
    }

    /// Entropy of the Gaussian before squashing, per state (SB3 logs −log π instead; this is
    /// the closed form used for logging policy spread).
    pub fn gaussian_entropy(&self) -> Tensor {
        (&self.log_std + 0.5 + HALF_LOG_2PI).sum_dim_intlist(-1, false, tch::Kind::Float)
    }
}

/// Σ_j log(1 − a_j² + ε): the log |det da/du| of tanh, as SB3 computes it.
fn tanh_log_det(action: &Tensor) -> Tensor {
    (action.square().neg() + (1.0 + TANH_EPS)).log().sum_dim_intlist(-1, false, tch::Kind::Float)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Direct formula: log N(u; m, s) − log(1 − tanh(u)² + ε), summed over dims, in f64.
    fn direct(u: &[f64], m: &[f64], s: &[f64]) -> f64 {
        u.iter()
            .zip(m.iter().zip(s))
            .map(|(&u, (&m, &s))| {
                let g =
                    -((u - m) * (u - m)) / (2.0 * s * s) - s.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln();
                g - (1.0 - u.tanh().powi(2) + TANH_EPS).ln()
            })
            .sum()
    }

    #[test]
    fn log_prob_matches_direct_formula() {
        let m = [0.3f64, -1.2];
        let s = [0.5f64, 1.7];
        let xi = [0.8f64, -0.4];
        let dist = SquashedGaussian::new(
            Tensor::from_slice(&[m[0] as f32, m[1] as f32]).view([1, 2]),
            Tensor::from_slice(&[s[0].ln() as f32, s[1].ln() as f32]).view([1, 2]),
        );
        let noise = Tensor::from_slice(&[xi[0] as f32, xi[1] as f32]).view([1, 2]);
        let (a, logp) = dist.squash_with_log_prob(&noise);
        let u: Vec<f64> = (0..2).map(|j| m[j] + s[j] * xi[j]).collect();
        let want = direct(&u, &m, &s);
        let got = logp.double_value(&[0]);
        assert!((got - want).abs() < 1e-4, "sampled log-prob {got} vs direct {want}");
        // Evaluating a given action (through atanh) agrees with the sampling path.
        let again = dist.log_prob(&a).double_value(&[0]);
        assert!((again - want).abs() < 1e-3, "log_prob(a) {again} vs direct {want}");
        let a0 = a.double_value(&[0, 0]);
        assert!((a0 - u[0].tanh()).abs() < 1e-6);
        assert!((dist.mode().double_value(&[0, 1]) - m[1].tanh()).abs() < 1e-6);
    }

    /// The hand-written gradients equal autograd's through `squash_with_log_prob`.
    #[test]
    fn squash_backward_matches_autograd() {
        tch::manual_seed(5);
        let opts = (tch::Kind::Float, tch::Device::Cpu);
        let mean = Tensor::randn([9, 3], opts).set_requires_grad(true);
        let log_std = (Tensor::randn([9, 3], opts) * 0.5).set_requires_grad(true);
        let noise = Tensor::randn([9, 3], opts);
        let (g_a, g_logp) = (Tensor::randn([9, 3], opts), Tensor::randn([9], opts));
        let dist = SquashedGaussian::new(mean.shallow_clone(), log_std.shallow_clone());
        let (a, logp) = dist.squash_with_log_prob(&noise);
        let loss = (&a * &g_a).sum(tch::Kind::Float) + (&logp * &g_logp).sum(tch::Kind::Float);
        let reference = Tensor::run_backward(&[loss], &[&mean, &log_std], false, false);
        let (g_mean, g_log_std) = tch::no_grad(|| dist.squash_backward(&noise, &a.detach(), &g_a, &g_logp));
        assert!(g_mean.allclose(&reference[0], 1e-4, 1e-5, false));
        assert!(g_log_std.allclose(&reference[1], 1e-4, 1e-5, false));
    }
}
