//! The distillation losses: imitation, ProtoPNet's cluster and separation costs, ProtoPool's
//! slot orthogonality and the mixture's σ fit.

use crate::policy::proto_actor::similarity;
use tch::{Kind, Tensor};

/// Imitation: mean over the batch and the action dimensions of (a_student − a_teacher)², both
/// in [-1, 1] (the unit of the paper's fidelity deviation).
pub fn imitation_loss(student: &Tensor, teacher: &Tensor) -> Tensor {
    (student - teacher).square().mean(Kind::Float)
}

/// Cluster loss (ProtoPNet): every state close to some prototype, mean_b min_k d_bk² for
/// distances [B, K].
pub fn cluster_loss(distance: &Tensor) -> Tensor {
    distance.square().min_dim(1, false).0.mean(Kind::Float)
}

/// Separation loss for regression: distinct slot prototypes at least `margin` apart,
/// mean over pairs k < l with `assignment[k] ≠ assignment[l]` of max(0, margin − ‖p̃_k − p̃_l‖)²
/// (0 with fewer than two distinct prototypes). Slots that picked the same pool prototype are
/// left to the orthogonality loss: their distance is 0 by construction and has no gradient.
pub fn separation_loss(prototypes: &Tensor, assignment: &[i64], margin: f64) -> Tensor {
    let k = assignment.len();
    let mut mask = vec![0f32; k * k];
    let mut pairs = 0usize;
    for a in 0..k {
        for b in a + 1..k {
            if assignment[a] != assignment[b] {
                mask[a * k + b] = 1.0;
                pairs += 1;
            }
        }
    }
    if pairs == 0 {
        return (prototypes * 0.0).sum(Kind::Float);
    }
    let mask = Tensor::from_slice(&mask).view([k as i64, k as i64]).to_device(prototypes.device());
    let (d, _) = similarity(prototypes, prototypes, 1e-4);
    ((-d + margin).relu().square() * mask).sum(Kind::Float) / pairs as f64
}

/// ProtoPool's orthogonality of the slots: mean over pairs k ≠ l of ⟨q_k, q_l⟩ with
/// q_k = softmax(logits_k) (noise-free); 0 when the slots put their mass on different
/// prototypes, 1 when two slots pick the same one surely.
pub fn slot_orthogonality_loss(slot_logits: &Tensor) -> Tensor {
    let k = slot_logits.size()[0];
    if k < 2 {
        return (slot_logits * 0.0).sum(Kind::Float);
    }
    let q = slot_logits.softmax(-1, Kind::Float);
    let gram = q.matmul(&q.tr());
    let off = gram.sum(Kind::Float) - gram.diagonal(0, 0, 1).sum(Kind::Float);
    off / (k * (k - 1)) as f64
}

/// σ fit: mean of (log σ_z − log σ_teacher)² with σ_z = Σ_k P_k σ_k and P detached, so the
/// fit moves σ_k only and never the action.
pub fn sigma_loss(weights: &Tensor, sigma: &Tensor, teacher_std: &Tensor) -> Tensor {
    (weights.detach().matmul(sigma).log() - teacher_std.log()).square().mean(Kind::Float)
}
