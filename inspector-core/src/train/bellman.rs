//! The two SAC critic formulas both agents share (paper eq. 4 and 5).

use tch::{Kind, Tensor};

/// y = r + γ (1 − d) (min_i Q̄_i(s', a') − α log π(a'|s')) (eq. 4). `next_min_q` [B, 1],
/// `next_log_prob` [B].
pub fn soft_target(
    rewards: &Tensor,
    dones: &Tensor,
    gamma: f64,
    next_min_q: &Tensor,
    next_log_prob: &Tensor,
    alpha: f64,
) -> Tensor {
    let next_v = next_min_q - next_log_prob.unsqueeze(-1) * alpha;
    rewards + (1.0 - dones) * gamma * next_v
}

/// L_Q = ½ Σ_i mean_B (Q_i − y)² (eq. 5, SB3's ½ Σ mse) for stacked Q-values [n, B, 1].
pub fn critic_loss(q: &Tensor, target: &Tensor) -> Tensor {
    let n = q.size()[0] as f64;
    (q - target).square().mean(Kind::Float) * (0.5 * n)
}

/// Critic i's share of L_Q, ½ mean_B (Q_i − y)², and its gradient ∂L_Q/∂Q_i = (Q_i − y)/B, for
/// the hand-differentiated update; `q` [B, 1]. Summed over i this is [`critic_loss`].
pub fn critic_member_loss_and_grad(q: &Tensor, target: &Tensor) -> (f64, Tensor) {
    let diff = q - target;
    let loss = diff.square().mean(Kind::Float).double_value(&[]) * 0.5;
    (loss, diff / q.size()[0] as f64)
}
