//! The ProtoActor (paper Section 4, Algorithm 1): N prototypes p_i in the encoder's latent
//! space, each with an importance τ_i ≥ 0 and a Gaussian N(μ_i, σ_i) over u before tanh. For a
//! latent z: sim_i = log((d_i + 1) / (d_i + ε)), d_i = ‖z − p_i‖₂ (eq. 8); P = softmax(τ ⊙ sim)
//! (eq. 10); μ_z = Σ P_i μ_i, σ_z = Σ P_i σ_i (eq. 11); a = tanh(u), u ~ N(μ_z, σ_z). How τ, σ
//! and d are parameterised for training: docs/protosac.md, "Model".

use super::actor::{LOG_STD_MAX, LOG_STD_MIN};
use super::squashed_gaussian::SquashedGaussian;
use crate::checkpoint::{copy_checked, TensorMap};
use crate::error::Result;
use tch::nn::{self, Init};
use tch::{Kind, Tensor};

/// Smallest squared distance, see the module doc.
const MIN_SQ_DIST: f64 = 1e-30;

#[derive(Debug)]
pub struct ProtoActor {
    /// p_i: [N, H].
    pub prototypes: Tensor,
    /// τ̃: [N], τ = softplus(τ̃).
    pub tau_raw: Tensor,
    /// μ_i: [N, A].
    pub mu: Tensor,
    /// log σ̃_i: [N, A].
    pub log_sigma: Tensor,
    /// ε of eq. 8.
    pub sim_eps: f64,
}

/// Everything eq. 8–11 compute for a batch of latents.
pub struct ProtoOutput {
    /// [B, N]
    pub distance: Tensor,
    /// [B, N]
    pub similarity: Tensor,
    /// P: [B, N]
    pub weights: Tensor,
    /// μ_z: [B, A]
    pub mean: Tensor,
    /// σ_z: [B, A]
    pub std: Tensor,
}

impl ProtoOutput {
    pub fn dist(&self) -> SquashedGaussian {
        SquashedGaussian::new(self.mean.shallow_clone(), self.std.log())
    }
}

impl ProtoActor {
    pub fn new(path: &nn::Path, n: i64, latent_dim: i64, act_dim: i64, sim_eps: f64) -> Self {
        // Placeholders: prototypes are set from encoded replay states (eq. 12) before use.
        let prototypes = path.var("prototypes", &[n, latent_dim], Init::Randn { mean: 0.0, stdev: 1.0 });
        // τ ~ U(0.5, 1.5) through the inverse softplus (ProtoSacAgent re-draws it when it
        // chooses the prototypes).
        let tau_raw = path.var("tau_raw", &[n], Init::Const(0.0));
        tch::no_grad(|| {
            tau_raw
                .shallow_clone()
                .copy_(&inverse_softplus(&(Tensor::rand([n], (Kind::Float, path.device())) + 0.5)));
        });
        // As SAC's initial policy: mean 0, σ = 1.
        let mu = path.var("mu", &[n, act_dim], Init::Const(0.0));
        let log_sigma = path.var("log_sigma", &[n, act_dim], Init::Const(0.0));
        Self { prototypes, tau_raw, mu, log_sigma, sim_eps }
    }

    /// New handles to the same tensors (to move into another thread).
    pub fn handles(&self) -> Self {
        Self {
            prototypes: self.prototypes.shallow_clone(),
            tau_raw: self.tau_raw.shallow_clone(),
            mu: self.mu.shallow_clone(),
            log_sigma: self.log_sigma.shallow_clone(),
            sim_eps: self.sim_eps,
        }
    }

    pub fn n_prototypes(&self) -> i64 {
        self.prototypes.size()[0]
    }

    /// τ ≥ 0 as used in eq. 10.
    pub fn tau(&self) -> Tensor {
        self.tau_raw.softplus()
    }

    /// σ_i > 0 as used in eq. 11.
    pub fn sigma(&self) -> Tensor {
        self.log_sigma.clamp(LOG_STD_MIN, LOG_STD_MAX).exp()
    }

    /// sim(z, p_i) of eq. 8 for latents [B, H] against prototypes [N, H]: (distance, sim).
    pub fn similarity(&self, z: &Tensor, prototypes: &Tensor) -> (Tensor, Tensor) {
        similarity(z, prototypes, self.sim_eps)
    }

    /// Eq. 8–11 for latents z [B, H].
    pub fn forward(&self, z: &Tensor) -> ProtoOutput {
        self.forward_masked(z, None)
    }

    /// Eq. 8–11 with some prototypes removed, see [`mixture`].
    pub fn forward_masked(&self, z: &Tensor, keep: Option<&Tensor>) -> ProtoOutput {
        mixture(z, &self.prototypes, &self.tau(), &self.mu, &self.sigma(), self.sim_eps, keep)
    }

    /// L_τ = Σ_i τ_i (eq. 13).
    pub fn tau_loss(&self) -> Tensor {
        self.tau().sum(Kind::Float)
    }

    /// L_orth = ‖P Pᵀ − I‖_F over the prototype matrix (eq. 14).
    pub fn orth_loss(&self) -> Tensor {
        let n = self.n_prototypes();
        let gram = self.prototypes.matmul(&self.prototypes.tr());
        (gram - Tensor::eye(n, (Kind::Float, self.prototypes.device()))).square().sum(Kind::Float).sqrt()
    }

    /// L_ent = Σ_n P log P, averaged over the batch (eq. 15); 0·log 0 counts as 0.
    pub fn neg_entropy_loss(weights: &Tensor) -> Tensor {
        (weights * weights.clamp_min(1e-30).log()).sum_dim_intlist(-1, false, Kind::Float).mean(Kind::Float)
    }

    /// Replaces prototype `i` with latent `z` [H], Gaussian (μ, σ) and, with `tau_range`, a
    /// random τ drawn uniformly from [low, high] (`None` keeps the learned τ_i).
    pub fn set_prototype(
        &mut self,
        i: i64,
        z: &Tensor,
        mu: &Tensor,
        sigma: &Tensor,
        tau_range: Option<[f64; 2]>,
    ) {
        tch::no_grad(|| {
            self.prototypes.get(i).copy_(z);
            self.mu.get(i).copy_(mu);
            self.log_sigma.get(i).copy_(&sigma.log());
            if let Some([tau_low, tau_high]) = tau_range {
                let u = Tensor::rand([1], (Kind::Float, self.tau_raw.device()));
                let tau = (u * (tau_high - tau_low) + tau_low).clamp_min(1e-6);
                self.tau_raw.get(i).copy_(&inverse_softplus(&tau).squeeze());
            }
        });
    }

    /// The interpretable tensors of the checkpoint contract (DESIGN.md): `actor.prototypes`,
    /// `actor.tau`, `actor.mu`, `actor.sigma`, with the values eq. 8–11 use; plus the raw
    /// training parameters so that training can resume exactly.
    pub fn state_dict(&self) -> Vec<(String, Tensor)> {
        tch::no_grad(|| {
            vec![
                ("actor.prototypes".into(), self.prototypes.detach().copy()),
                ("actor.tau".into(), self.tau().detach()),
                ("actor.mu".into(), self.mu.detach().copy()),
                ("actor.sigma".into(), self.sigma().detach()),
                ("actor.tau_raw".into(), self.tau_raw.detach().copy()),
                ("actor.log_sigma".into(), self.log_sigma.detach().copy()),
            ]
        })
    }

    pub fn load_state_dict(&mut self, t: &TensorMap) -> Result<()> {
        t.copy_into("actor.prototypes", &mut self.prototypes)?;
        t.copy_into("actor.mu", &mut self.mu)?;
        t.copy_into("actor.tau_raw", &mut self.tau_raw)?;
        t.copy_into("actor.log_sigma", &mut self.log_sigma)?;
        // The raw parameters must reproduce the stored values.
        let tau = t.get("actor.tau")?;
        copy_checked("actor.tau", tau, &mut self.tau().detach())?;
        Ok(())
    }
}

/// d_i = ‖z − p_i‖₂ and sim_i (eq. 8) for latents z [B, H] and prototypes [N, H].
pub fn similarity(z: &Tensor, prototypes: &Tensor, sim_eps: f64) -> (Tensor, Tensor) {
    let sq = (z.unsqueeze(1) - prototypes.unsqueeze(0)).square().sum_dim_intlist(-1, false, Kind::Float);
    let d = sq.clamp_min(MIN_SQ_DIST).sqrt();
    let sim = ((&d + 1.0) / (&d + sim_eps)).log();
    (d, sim)
}

/// Eq. 8–11 from the interpretable tensors (the same ones a checkpoint stores): prototypes
/// [N, H], τ [N], μ [N, A], σ [N, A]. `keep` [N] (1 keep, 0 remove) renormalises the softmax
/// over the kept prototypes only, which is how fidelity and pruning remove prototypes.
pub fn mixture(
    z: &Tensor,
    prototypes: &Tensor,
    tau: &Tensor,
    mu: &Tensor,
    sigma: &Tensor,
    sim_eps: f64,
    keep: Option<&Tensor>,
) -> ProtoOutput {
    let (distance, similarity) = similarity(z, prototypes, sim_eps);
    let mut logits = &similarity * tau.unsqueeze(0);
    if let Some(keep) = keep {
        logits = logits.masked_fill(&keep.eq(0.0).unsqueeze(0), f64::NEG_INFINITY);
    }
    let weights = logits.softmax(-1, Kind::Float);
    let mean = weights.matmul(mu);
    let std = weights.matmul(sigma);
    ProtoOutput { distance, similarity, weights, mean, std }
}

/// Eq. 8–9, Shared-PW-Net's prediction layer: a_j = Σ_i W_ji sim(z, p_i) for latents z
/// [B, H], prototypes [N, H], W [A, N]; `keep` [N] (1 keep, 0 remove) drops the removed
/// prototypes' terms. Returns (distance, similarity, sim shares over the kept prototypes,
/// the prediction before tanh).
pub fn linear_prediction(
    z: &Tensor,
    prototypes: &Tensor,
    weight: &Tensor,
    sim_eps: f64,
    keep: Option<&Tensor>,
) -> (Tensor, Tensor, Tensor, Tensor) {
    let (distance, similarity) = similarity(z, prototypes, sim_eps);
    let kept = match keep {
        Some(k) => &similarity * k.unsqueeze(0),
        None => similarity.shallow_clone(),
    };
    let shares = &kept / kept.sum_dim_intlist(-1, true, Kind::Float).clamp_min(1e-30);
    let mean = kept.matmul(&weight.tr());
    (distance, similarity, shares, mean)
}

/// softplus⁻¹(y) = log(exp(y) − 1).
fn inverse_softplus(y: &Tensor) -> Tensor {
    y.expm1().log()
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    fn actor() -> (nn::VarStore, ProtoActor) {
        let vs = nn::VarStore::new(Device::Cpu);
        let mut a = ProtoActor::new(&vs.root(), 3, 2, 1, 1e-4);
        tch::no_grad(|| {
            a.prototypes.copy_(&Tensor::from_slice(&[0.0f32, 0.0, 3.0, 4.0, -1.0, 0.0]).view([3, 2]));
            a.tau_raw.copy_(&inverse_softplus(&Tensor::from_slice(&[1.0f32, 2.0, 0.5])));
            a.mu.copy_(&Tensor::from_slice(&[0.5f32, -1.0, 2.0]).view([3, 1]));
            a.log_sigma.copy_(&Tensor::from_slice(&[0.1f32, 0.2, 0.3]).view([3, 1]).log());
        });
        let _ = &mut a;
        (vs, a)
    }

    #[test]
    fn similarity_softmax_mixture_match_hand_computation() {
        let (_vs, a) = actor();
        let z = Tensor::from_slice(&[0.0f32, 0.0]).view([1, 2]);
        let out = a.forward(&z);
        // distances 0, 5, 1
        let eps = 1e-4f64;
        let sims = [(1.0f64 / eps).ln(), (6.0f64 / (5.0 + eps)).ln(), (2.0f64 / (1.0 + eps)).ln()];
        let taus = [1.0, 2.0, 0.5];
        let logits: Vec<f64> = sims.iter().zip(&taus).map(|(s, t)| s * t).collect();
        let m = logits.iter().cloned().fold(f64::MIN, f64::max);
        let ex: Vec<f64> = logits.iter().map(|l| (l - m).exp()).collect();
        let zsum: f64 = ex.iter().sum();
        let p: Vec<f64> = ex.iter().map(|e| e / zsum).collect();
        for i in 0..3 {
            assert!((out.similarity.double_value(&[0, i]) - sims[i as usize]).abs() < 1e-4);
            assert!((out.weights.double_value(&[0, i]) - p[i as usize]).abs() < 1e-6);
        }
        let mu = 0.5 * p[0] - 1.0 * p[1] + 2.0 * p[2];
        let sd = 0.1 * p[0] + 0.2 * p[1] + 0.3 * p[2];
        assert!((out.mean.double_value(&[0, 0]) - mu).abs() < 1e-6);
        assert!((out.std.double_value(&[0, 0]) - sd).abs() < 1e-6);
    }

    #[test]
    fn gradient_is_finite_at_a_prototype() {
        let (_vs, a) = actor();
        let z = Tensor::from_slice(&[0.0f32, 0.0]).view([1, 2]).set_requires_grad(true);
        let out = a.forward(&z);
        out.mean.sum(Kind::Float).backward();
        let g = Vec::<f32>::try_from(z.grad().flatten(0, -1)).unwrap();
        assert!(g.iter().all(|v| v.is_finite()), "{g:?}");
        let gp = Vec::<f32>::try_from(a.prototypes.grad().flatten(0, -1)).unwrap();
        assert!(gp.iter().all(|v| v.is_finite()), "{gp:?}");
    }

    #[test]
    fn removing_a_prototype_renormalises_over_the_rest() {
        let (_vs, a) = actor();
        let z = Tensor::from_slice(&[0.5f32, 0.5, 2.0, 2.0]).view([2, 2]);
        let full = a.forward(&z);
        let keep = Tensor::from_slice(&[0.0f32, 1.0, 1.0]);
        let part = a.forward_masked(&z, Some(&keep));
        for b in 0..2 {
            assert_eq!(part.weights.double_value(&[b, 0]), 0.0);
            let rest = full.weights.double_value(&[b, 1]) + full.weights.double_value(&[b, 2]);
            for i in 1..3 {
                let want = full.weights.double_value(&[b, i]) / rest;
                assert!((part.weights.double_value(&[b, i]) - want).abs() < 1e-6);
            }
            let s: f64 = (0..3).map(|i| part.weights.double_value(&[b, i])).sum();
            assert!((s - 1.0).abs() < 1e-6);
        }
    }

    #[test]
    fn loss_terms() {
        let (_vs, a) = actor();
        assert!((a.tau_loss().double_value(&[]) - 3.5).abs() < 1e-5);
        // P Pᵀ for p = (0,0), (3,4), (-1,0): [[0,0,0],[0,25,-3],[0,-3,1]]; minus I.
        let want = (1.0f64 + 24.0 * 24.0 + 9.0 + 9.0 + 0.0).sqrt();
        assert!((a.orth_loss().double_value(&[]) - want).abs() < 1e-4);
        let w = Tensor::from_slice(&[0.5f32, 0.5, 0.0, 1.0, 0.0, 0.0]).view([2, 3]);
        let want = (2.0 * 0.5 * 0.5f64.ln() + 0.0) / 2.0;
        assert!((ProtoActor::neg_entropy_loss(&w).double_value(&[]) - want).abs() < 1e-6);
    }
}
