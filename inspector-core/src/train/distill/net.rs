//! The student on top of the teacher's latent: the learned projection, the prototype pool, the
//! slots and the prediction layer (eq. 9, or the mixture), with ProtoPNet's projection step.

use super::losses::sigma_loss;
use super::{DistillHyperparams, PredictionLayer};
use crate::policy::actor::{LOG_STD_MAX, LOG_STD_MIN};
use crate::policy::encoders::layernorm_tanh;
use crate::policy::mlp::Linear;
use crate::policy::proto_actor::{linear_prediction, mixture, similarity};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use tch::nn::{self, Init};
use tch::{Device, Kind, Tensor};

/// Std of the initial slot logits (ProtoPool's slot distributions start nearly uniform).
const SLOT_LOGIT_INIT_STD: f64 = 1.0;

/// What one projection did to pool prototype `pool_index`.
#[derive(Clone, Debug, Serialize)]
pub struct Projection {
    pub pool_index: usize,
    /// The data row it now equals.
    pub row: usize,
    /// ‖p_old − z_row‖₂: how far it moved.
    pub moved: f32,
}

/// The trainable network on top of the teacher's latent.
pub struct SharedPwNet {
    _vs: nn::VarStore,
    /// The learned projection: ReLU between layers, `layernorm_tanh` after the last.
    pub projection: Vec<Linear>,
    /// The pool P: [M, H].
    pub pool: Tensor,
    /// Slot logits: [K, M].
    pub slot_logits: Tensor,
    /// τ_k = softplus(τ̃_k): [K].
    pub tau_raw: Tensor,
    /// μ_k: [K, A], the regression head's per-slot action values (before tanh).
    pub mu: Tensor,
    /// log σ_k: [K, A].
    pub log_sigma: Tensor,
    /// W: [A, K], eq. 9's prediction layer (torch Linear layout, no bias).
    pub prediction: Tensor,
    pub layer: PredictionLayer,
    pub sim_eps: f64,
    /// The data row each pool prototype was last projected onto (`None`: not yet).
    pub pool_sources: Vec<Option<usize>>,
}

impl SharedPwNet {
    /// A fresh network over teacher latents of width `input_dim` (uses torch's global RNG for
    /// the initial weights; [`distill`] seeds it).
    pub fn new(input_dim: i64, act_dim: i64, hp: &DistillHyperparams, device: Device) -> Self {
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let mut fan_in = input_dim;
        let mut projection = Vec::new();
        for (k, &h) in hp.projection_arch.iter().chain(std::iter::once(&hp.latent_dim)).enumerate() {
            projection.push(Linear::new(&(&root / "projection"), &k.to_string(), fan_in, h));
            fan_in = h;
        }
        let (m, k, h) = (hp.pool_size, hp.n_prototypes, hp.latent_dim);
        // Placeholders until `init_pool` puts the pool on encoded training states.
        let pool = root.var("pool", &[m, h], Init::Randn { mean: 0.0, stdev: 0.5 });
        // A mild random preference per slot at first; the Gumbel noise still explores.
        let slot_logits =
            root.var("slot_logits", &[k, m], Init::Randn { mean: 0.0, stdev: SLOT_LOGIT_INIT_STD });
        let tau_raw = root.var("tau_raw", &[k], Init::Const(inverse_softplus(hp.tau_init.max(1e-3))));
        let mu = root.var("mu", &[k, act_dim], Init::Randn { mean: 0.0, stdev: 0.1 });
        let log_sigma = root.var("log_sigma", &[k, act_dim], Init::Const(0.0));
        let prediction =
            root.var("prediction", &[act_dim, k], Init::Randn { mean: 0.0, stdev: hp.prediction_init_std });
        Self {
            _vs: vs,
            projection,
            pool,
            slot_logits,
            tau_raw,
            mu,
            log_sigma,
            prediction,
            layer: hp.prediction_layer,
            sim_eps: hp.sim_eps,
            pool_sources: vec![None; m as usize],
        }
    }

    pub fn n_slots(&self) -> i64 {
        self.slot_logits.size()[0]
    }

    pub fn pool_size(&self) -> i64 {
        self.pool.size()[0]
    }

    /// z = layernorm_tanh(projection(h)) for teacher latents h [B, F].
    pub fn encode(&self, h: &Tensor) -> Tensor {
        let n = self.projection.len();
        let mut x = h.shallow_clone();
        for (k, l) in self.projection.iter().enumerate() {
            x = l.forward(&x);
            x = if k + 1 < n { x.relu() } else { layernorm_tanh(&x) };
        }
        x
    }

    /// τ ≥ 0 as used in eq. 10.
    pub fn tau(&self) -> Tensor {
        self.tau_raw.softplus()
    }

    /// σ_k > 0 (the same range as SAC's std).
    pub fn sigma(&self) -> Tensor {
        self.log_sigma.clamp(LOG_STD_MIN, LOG_STD_MAX).exp()
    }

    /// The pool prototype each slot selects without noise: argmax of its logits.
    pub fn assignment(&self) -> Vec<i64> {
        to_i64(&self.slot_logits.detach().argmax(-1, false))
    }

    /// The one-hot [K, M] of [`Self::assignment`].
    pub fn assignment_matrix(&self) -> Tensor {
        let idx = self.slot_logits.detach().argmax(-1, true);
        self.slot_logits.detach().zeros_like().scatter_value(-1, &idx, 1.0)
    }

    /// p̃ = Q P: the slot prototypes [K, H] for an assignment Q [K, M].
    pub fn slot_prototypes(&self, q: &Tensor) -> Tensor {
        q.matmul(&self.pool)
    }

    /// Eq. 8 and the prediction layer over the slot prototypes of assignment Q for latents
    /// z [B, H].
    pub fn forward(&self, z: &Tensor, q: &Tensor) -> StudentOutput {
        self.predict(z, &self.slot_prototypes(q))
    }

    /// Eq. 8 and the prediction layer over given slot prototypes [K, H].
    pub fn predict(&self, z: &Tensor, prototypes: &Tensor) -> StudentOutput {
        match self.layer {
            PredictionLayer::Linear => {
                let (distance, _, weights, mean) =
                    linear_prediction(z, prototypes, &self.prediction, self.sim_eps, None);
                StudentOutput { distance, weights, mean }
            }
            PredictionLayer::Mixture => {
                let o = mixture(z, prototypes, &self.tau(), &self.mu, &self.sigma(), self.sim_eps, None);
                StudentOutput { distance: o.distance, weights: o.weights, mean: o.mean }
            }
        }
    }

    /// The σ fit's loss: the mixture's σ_z against the teacher's std, P detached (none for the
    /// linear layer, which has no σ).
    pub(super) fn sigma_fit(&self, out: &StudentOutput, teacher_std: &Tensor) -> Option<Tensor> {
        (self.layer == PredictionLayer::Mixture).then(|| sigma_loss(&out.weights, &self.sigma(), teacher_std))
    }

    /// The representation (learning rate `learning_rate`): the projection and the pool.
    pub fn body_parameters(&self) -> Vec<Tensor> {
        let mut v: Vec<Tensor> =
            self.projection.iter().flat_map(|l| [l.weight.shallow_clone(), l.bias.shallow_clone()]).collect();
        v.push(self.pool.shallow_clone());
        v
    }

    /// The prediction layer alone (the last-layer stage): W, or τ̃, μ, log σ.
    pub fn head_parameters(&self) -> Vec<Tensor> {
        match self.layer {
            PredictionLayer::Linear => vec![self.prediction.shallow_clone()],
            PredictionLayer::Mixture => {
                vec![self.tau_raw.shallow_clone(), self.mu.shallow_clone(), self.log_sigma.shallow_clone()]
            }
        }
    }

    /// Puts the pool on M distinct training latents drawn at random (as eq. 12 starts
    /// ProtoSAC's prototypes on real states), recording the rows.
    pub fn init_pool(&mut self, latents: &Tensor, rows: &[usize], rng: &mut ChaCha8Rng) {
        let m = self.pool_size() as usize;
        let picks: Vec<usize> = rand::seq::index::sample(rng, rows.len(), m).into_vec();
        tch::no_grad(|| {
            for (j, &b) in picks.iter().enumerate() {
                self.pool.get(j as i64).copy_(&latents.get(b as i64));
                self.pool_sources[j] = Some(rows[b]);
            }
        });
    }

    /// ProtoPNet's projection: each pool prototype moves onto the nearest *unclaimed* training
    /// latent (`latents` [N, H] are the encodings of data rows `rows`). Prototypes are served
    /// in order of their nearest distance, so two prototypes never land on the same state and
    /// the one nearest to a contested state gets it.
    pub fn project(&mut self, latents: &Tensor, rows: &[usize]) -> Vec<Projection> {
        let (m, n) = (self.pool_size() as usize, rows.len());
        assert!(n >= m, "{n} states cannot hold {m} distinct prototypes");
        let d = tch::no_grad(|| similarity(&self.pool.detach(), latents, self.sim_eps).0);
        let d = to_vec(&d);
        let nearest = |j: usize, taken: &[bool]| {
            (0..n)
                .filter(|&b| !taken[b])
                .min_by(|&a, &b| d[j * n + a].total_cmp(&d[j * n + b]))
                .expect("a free state")
        };
        let free = vec![false; n];
        let mut order: Vec<usize> = (0..m).collect();
        let first: Vec<f32> = (0..m).map(|j| d[j * n + nearest(j, &free)]).collect();
        order.sort_by(|&a, &b| first[a].total_cmp(&first[b]).then(a.cmp(&b)));
        let mut taken = free;
        let mut out = Vec::with_capacity(m);
        tch::no_grad(|| {
            for &j in &order {
                let b = nearest(j, &taken);
                taken[b] = true;
                self.pool.get(j as i64).copy_(&latents.get(b as i64));
                self.pool_sources[j] = Some(rows[b]);
                out.push(Projection { pool_index: j, row: rows[b], moved: d[j * n + b] });
            }
        });
        out.sort_by_key(|p| p.pool_index);
        out
    }

    /// For prototypes [K, H]: the nearest of `latents` [N, H] (index into them) and its distance.
    pub fn nearest(&self, prototypes: &Tensor, latents: &Tensor) -> (Vec<i64>, Vec<f32>) {
        tch::no_grad(|| {
            let (d, _) = similarity(&prototypes.detach(), latents, self.sim_eps);
            let (dist, arg) = d.min_dim(1, false);
            (to_i64(&arg), to_vec(&dist))
        })
    }
}

/// The student's output for a batch.
pub struct StudentOutput {
    /// [B, K]: ‖z − p̃_k‖.
    pub distance: Tensor,
    /// [B, K]: P (mixture) or the similarity shares (linear).
    pub weights: Tensor,
    /// [B, A]: the action before tanh.
    pub mean: Tensor,
}

pub(super) fn inverse_softplus(y: f64) -> f64 {
    y.exp_m1().ln()
}

pub(super) fn to_vec(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(t.detach().to_device(Device::Cpu).to_kind(Kind::Float).flatten(0, -1)).expect("f32")
}

pub(super) fn to_i64(t: &Tensor) -> Vec<i64> {
    Vec::<i64>::try_from(t.to_device(Device::Cpu).flatten(0, -1)).expect("i64")
}

/// Rows per chunk when encoding or scoring the whole data set (bounds memory, not results).
pub(super) const EVAL_CHUNK: i64 = 4096;

pub(super) fn index(t: &Tensor, rows: &[usize]) -> Tensor {
    let idx: Vec<i64> = rows.iter().map(|&r| r as i64).collect();
    t.index_select(0, &Tensor::from_slice(&idx).to_device(t.device()))
}

/// z for data rows `rows`, in chunks.
pub(super) fn encode_rows(net: &SharedPwNet, h: &Tensor, rows: &[usize]) -> Tensor {
    tch::no_grad(|| {
        let parts: Vec<Tensor> = rows.chunks(EVAL_CHUNK as usize).map(|c| net.encode(&index(h, c))).collect();
        Tensor::cat(&parts, 0)
    })
}
