//! The ProtoActor's mixture (eq. 8–11) over a batch of latents without autograd, and its
//! backward written out together with the actor's regularisers (eq. 13–15): the actor's part
//! of ProtoSAC's two-thread update (`train/protosac/parallel_update.rs`). The forward is the
//! serving model's own (inspector-explain's `Similarities::of` and `Head::output`), so training
//! and explanations compute P with one implementation; the backward's formulas:
//! docs/training-speed.md, "The ProtoActor's backward".

use super::actor::{LOG_STD_MAX, LOG_STD_MIN};
use super::proto_actor::ProtoActor;
use crate::explain::model::{Head, Similarities};
use tch::{Kind, Tensor};

/// Smallest P inside the log of L_ent (`ProtoActor::neg_entropy_loss`).
const MIN_ENT_WEIGHT: f32 = 1e-30;
/// Smallest squared distance before the square root (`proto_actor::similarity`).
const MIN_SQ_DIST: f32 = 1e-30;
/// Above this, torch's softplus is the identity (its `threshold`), and so is its gradient.
const SOFTPLUS_THRESHOLD: f32 = 20.0;

fn host(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(t.detach().to_kind(Kind::Float).flatten(0, -1)).expect("a float tensor")
}

/// The actor's parameters as row-major host vectors, read once per update (N prototypes of
/// H latent dimensions, A action dimensions).
pub struct MixtureParams {
    pub n: usize,
    pub latent_dim: usize,
    pub act_dim: usize,
    /// p_i: N × H.
    pub prototypes: Vec<f32>,
    /// τ̃ [N] (τ = softplus τ̃) and log σ̃ [N × A] (σ = exp clamp log σ̃), for the gradients.
    pub tau_raw: Vec<f32>,
    pub log_sigma: Vec<f32>,
    /// τ, μ and σ as eq. 10–11 use them.
    pub head: Head,
    pub sim_eps: f32,
}

impl MixtureParams {
    pub fn read(actor: &ProtoActor) -> Self {
        let size = actor.mu.size();
        let (n, act_dim) = (size[0] as usize, size[1] as usize);
        let prototypes = host(&actor.prototypes);
        Self {
            n,
            latent_dim: prototypes.len() / n,
            act_dim,
            prototypes,
            tau_raw: host(&actor.tau_raw),
            log_sigma: host(&actor.log_sigma),
            head: Head::Mixture { tau: host(&actor.tau()), mu: host(&actor.mu), sigma: host(&actor.sigma()) },
            sim_eps: actor.sim_eps as f32,
        }
    }

    fn tau_mu_sigma(&self) -> (&[f32], &[f32], &[f32]) {
        match &self.head {
            Head::Mixture { tau, mu, sigma } => (tau, mu, sigma),
            Head::Linear { .. } => unreachable!("MixtureParams::read builds a mixture"),
        }
    }
}

/// Eq. 8–11 for a batch of B latents, kept for the backward: row-major B × N and B × A.
pub struct MixtureBatch {
    pub batch: usize,
    /// z: B × H (the actor's detached view of the latent).
    pub latent: Vec<f32>,
    pub distance: Vec<f32>,
    pub similarity: Vec<f32>,
    /// P.
    pub weights: Vec<f32>,
    /// μ_z and σ_z.
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

/// The gradients of the actor's loss with respect to its parameters, shaped as they are.
pub struct MixtureGrads {
    pub prototypes: Tensor,
    pub mu: Tensor,
    pub log_sigma: Tensor,
    pub tau_raw: Tensor,
}

/// The regularisers' weights in L = L_π + α L_ent + γ L_orth + γ L_τ (eq. 16); `None`: the
/// term is off.
pub struct Regularisers {
    pub tau: f64,
    pub orth: Option<f64>,
    pub ent: Option<f64>,
}

/// The regularisers' values (reported whether or not they are on).
pub struct RegulariserValues {
    pub tau_loss: f64,
    pub orth_loss: f64,
    pub ent_loss: f64,
}

impl MixtureBatch {
    /// Eq. 8–11 for latents z [B, H].
    pub fn forward(params: &MixtureParams, z: &Tensor) -> Self {
        let latent = host(z);
        let batch = latent.len() / params.latent_dim;
        let (n, a) = (params.n, params.act_dim);
        let mut out = Self {
            batch,
            distance: Vec::with_capacity(batch * n),
            similarity: Vec::with_capacity(batch * n),
            weights: Vec::with_capacity(batch * n),
            mean: Vec::with_capacity(batch * a),
            std: Vec::with_capacity(batch * a),
            latent: Vec::new(),
        };
        for row in latent.chunks_exact(params.latent_dim) {
            let sims = Similarities::of(row, &params.prototypes, params.latent_dim, params.sim_eps);
            let head = params.head.output(&sims.similarity, a, None);
            out.distance.extend(sims.distance);
            out.similarity.extend(sims.similarity);
            out.weights.extend(head.weights);
            out.mean.extend(head.mean);
            out.std.extend(head.std.expect("a mixture has σ_z"));
        }
        out.latent = latent;
        out
    }

    fn tensor(&self, values: &[f32], cols: usize) -> Tensor {
        Tensor::from_slice(values).view([self.batch as i64, cols as i64])
    }

    /// μ_z [B, A].
    pub fn mean_tensor(&self) -> Tensor {
        self.tensor(&self.mean, self.mean.len() / self.batch)
    }

    /// σ_z [B, A].
    pub fn std_tensor(&self) -> Tensor {
        self.tensor(&self.std, self.std.len() / self.batch)
    }

    /// The regularisers' values and gradients: L_τ = Σ τ (eq. 13), L_orth = ‖P Pᵀ − I‖_F over
    /// the prototype matrix (eq. 14), L_ent = mean_b Σ_n P log P (eq. 15), and ∂L/∂θ of the
    /// loss whose gradients are `g_mean` = ∂L/∂μ_z and `g_std` = ∂L/∂σ_z (both [B, A]) plus
    /// the regularisers weighted by `reg`. Mirrors autograd through `ProtoActor::forward` and
    /// its losses, including torch's conventions at the clamps.
    pub fn backward(
        &self,
        params: &MixtureParams,
        g_mean: &Tensor,
        g_std: &Tensor,
        reg: &Regularisers,
    ) -> (MixtureGrads, RegulariserValues) {
        let (b, n, h, a) = (self.batch, params.n, params.latent_dim, params.act_dim);
        let (tau, mu, sigma) = params.tau_mu_sigma();
        let (g_mean, g_std) = (host(g_mean), host(g_std));
        let ent_scale = reg.ent.map(|w| w as f32 / b as f32);

        let mut g_mu = vec![0f32; n * a];
        let mut g_sigma = vec![0f32; n * a];
        let mut g_tau = vec![0f32; n];
        let mut g_p = vec![0f32; n * h];
        let mut g_weights = vec![0f32; n];
        let mut ent_loss = 0f64;
        for r in 0..b {
            let row = r * n..(r + 1) * n;
            let (w, sim, d) =
                (&self.weights[row.clone()], &self.similarity[row.clone()], &self.distance[row]);
            let (gm, gs) = (&g_mean[r * a..(r + 1) * a], &g_std[r * a..(r + 1) * a]);
            // μ_z = Σ P_i μ_i, σ_z = Σ P_i σ_i (eq. 11), and α L_ent's P log max(P, 1e-30).
            for i in 0..n {
                let (mu_i, sigma_i) = (&mu[i * a..(i + 1) * a], &sigma[i * a..(i + 1) * a]);
                let mut g = 0f32;
                for j in 0..a {
                    g += gm[j] * mu_i[j] + gs[j] * sigma_i[j];
                    g_mu[i * a + j] += w[i] * gm[j];
                    g_sigma[i * a + j] += w[i] * gs[j];
                }
                let clamped = w[i].max(MIN_ENT_WEIGHT);
                ent_loss += (w[i] * clamped.ln()) as f64;
                if let Some(scale) = ent_scale {
                    // d/dP [P log max(P, c)]: torch's clamp_min passes the gradient where P ≥ c.
                    let inner = if w[i] >= MIN_ENT_WEIGHT { w[i] / clamped } else { 0.0 };
                    g += scale * (clamped.ln() + inner);
                }
                g_weights[i] = g;
            }
            // P = softmax(τ ⊙ sim) (eq. 10): ∂/∂logit_i = P_i (g_i − Σ_k P_k g_k).
            let dot: f32 = w.iter().zip(&g_weights).map(|(p, g)| p * g).sum();
            let z = &self.latent[r * h..(r + 1) * h];
            for i in 0..n {
                let g_logit = w[i] * (g_weights[i] - dot);
                g_tau[i] += g_logit * sim[i];
                // sim = log((d + 1)/(d + ε)) (eq. 8): ∂sim/∂d = 1/(d + 1) − 1/(d + ε);
                // d = sqrt(max(‖z − p‖², 1e-30)): ∂d/∂‖z − p‖² = 1/(2d) above the clamp.
                let g_d = g_logit * tau[i] * (1.0 / (d[i] + 1.0) - 1.0 / (d[i] + params.sim_eps));
                if d[i] <= MIN_SQ_DIST.sqrt() {
                    // Below the clamp (z at p_i): torch's clamp_min passes no gradient.
                    continue;
                }
                // ∂‖z − p_i‖²/∂p_i = −2(z − p_i).
                let coef = -g_d / d[i];
                let p_i = &params.prototypes[i * h..(i + 1) * h];
                for ((gp, zk), pk) in g_p[i * h..(i + 1) * h].iter_mut().zip(z).zip(p_i) {
                    *gp += coef * (zk - pk);
                }
            }
        }
        let ent_loss = ent_loss / b as f64;

        // L_τ = Σ τ_i, τ = softplus τ̃: ∂τ/∂τ̃ = sigmoid τ̃ (1 above torch's threshold).
        let tau_loss: f64 = tau.iter().map(|&t| t as f64).sum();
        let g_tau_raw: Vec<f32> = g_tau
            .iter()
            .zip(&params.tau_raw)
            .map(|(g, &x)| {
                let g = g + reg.tau as f32;
                if x > SOFTPLUS_THRESHOLD {
                    g
                } else {
                    let e = x.exp();
                    g * e / (e + 1.0)
                }
            })
            .collect();
        // σ = exp(clamp(log σ̃)): torch's clamp passes the gradient inside [min, max].
        let g_log_sigma: Vec<f32> = g_sigma
            .iter()
            .zip(sigma)
            .zip(&params.log_sigma)
            .map(
                |((g, s), &x)| {
                    if (LOG_STD_MIN as f32..=LOG_STD_MAX as f32).contains(&x) {
                        g * s
                    } else {
                        0.0
                    }
                },
            )
            .collect();
        let orth_loss = orthogonality(params, reg.orth, &mut g_p);

        let shaped =
            |v: Vec<f32>, cols: usize| Tensor::from_slice(&v).view([(v.len() / cols) as i64, cols as i64]);
        let grads = MixtureGrads {
            prototypes: shaped(g_p, h),
            mu: shaped(g_mu, a),
            log_sigma: shaped(g_log_sigma, a),
            tau_raw: Tensor::from_slice(&g_tau_raw),
        };
        (grads, RegulariserValues { tau_loss, orth_loss, ent_loss })
    }
}

/// L_orth = ‖M‖_F with M = P Pᵀ − I over the prototype matrix (eq. 14); with a weight γ, adds
/// γ ∂L_orth/∂P = γ · 2 M P / L_orth to `g_p` (M is symmetric).
fn orthogonality(params: &MixtureParams, weight: Option<f64>, g_p: &mut [f32]) -> f64 {
    let (n, h) = (params.n, params.latent_dim);
    let p = &params.prototypes;
    let mut m = vec![0f32; n * n];
    let mut total = 0f64;
    for i in 0..n {
        for k in 0..n {
            let dot: f32 = p[i * h..(i + 1) * h].iter().zip(&p[k * h..(k + 1) * h]).map(|(x, y)| x * y).sum();
            let v = dot - if i == k { 1.0 } else { 0.0 };
            m[i * n + k] = v;
            total += (v * v) as f64;
        }
    }
    let loss = total.sqrt();
    if let Some(gamma) = weight {
        let scale = (gamma * 2.0 / loss) as f32;
        for i in 0..n {
            for k in 0..n {
                let c = scale * m[i * n + k];
                for (g, pk) in g_p[i * h..(i + 1) * h].iter_mut().zip(&p[k * h..(k + 1) * h]) {
                    *g += c * pk;
                }
            }
        }
    }
    loss
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{nn, Device};

    /// Forward and backward equal autograd through `ProtoActor::forward` and its losses, with
    /// a latent on a prototype (the distance clamp), a log σ̃ outside its clamp and a τ̃ above
    /// softplus's threshold.
    #[test]
    fn backward_matches_autograd() {
        tch::manual_seed(7);
        let opts = (Kind::Float, Device::Cpu);
        let vs = nn::VarStore::new(Device::Cpu);
        let (n, h, a, b) = (5, 4, 2, 9);
        let actor = ProtoActor::new(&vs.root(), n, h, a, 1e-4);
        tch::no_grad(|| {
            actor.prototypes.shallow_clone().copy_(&(Tensor::randn([n, h], opts) * 0.5));
            actor.mu.shallow_clone().copy_(&Tensor::randn([n, a], opts));
            actor.log_sigma.shallow_clone().copy_(&(Tensor::randn([n, a], opts) * 0.3));
            let _ = actor.log_sigma.get(1).get(0).fill_(-25.0);
            let _ = actor.tau_raw.get(2).fill_(21.0);
        });
        let z = Tensor::randn([b, h], opts).tanh();
        tch::no_grad(|| z.get(3).copy_(&actor.prototypes.get(4)));
        let (g_mean, g_std) = (Tensor::randn([b, a], opts), Tensor::randn([b, a], opts));
        let (gamma, alpha) = (0.3, 0.7);

        let out = actor.forward(&z);
        let loss = (&out.mean * &g_mean).sum(Kind::Float)
            + (&out.std * &g_std).sum(Kind::Float)
            + gamma * actor.tau_loss()
            + gamma * actor.orth_loss()
            + alpha * ProtoActor::neg_entropy_loss(&out.weights);
        let wrt = [&actor.prototypes, &actor.mu, &actor.log_sigma, &actor.tau_raw];
        let reference = Tensor::run_backward(&[&loss], &wrt, false, false);

        let params = MixtureParams::read(&actor);
        let mixture = MixtureBatch::forward(&params, &z);
        let close = |x: &Tensor, y: &Tensor, what: &str| {
            assert!(x.allclose(y, 1e-4, 1e-5, false), "{what}: {x:?} vs {y:?}");
        };
        close(&mixture.mean_tensor(), &out.mean, "μ_z");
        close(&mixture.std_tensor(), &out.std, "σ_z");
        let reg = Regularisers { tau: gamma, orth: Some(gamma), ent: Some(alpha) };
        let (grads, values) = mixture.backward(&params, &g_mean, &g_std, &reg);
        close(&grads.prototypes, &reference[0], "∂/∂p");
        close(&grads.mu, &reference[1], "∂/∂μ");
        close(&grads.log_sigma, &reference[2], "∂/∂log σ̃");
        close(&grads.tau_raw, &reference[3], "∂/∂τ̃");
        assert_eq!(grads.log_sigma.double_value(&[1, 0]), 0.0, "clamped log σ̃ gets no gradient");
        let value = |t: Tensor| t.double_value(&[]);
        assert!((values.tau_loss - value(actor.tau_loss())).abs() < 1e-4);
        assert!((values.orth_loss - value(actor.orth_loss())).abs() < 1e-4);
        assert!((values.ent_loss - value(ProtoActor::neg_entropy_loss(&out.weights))).abs() < 1e-5);
    }
}
