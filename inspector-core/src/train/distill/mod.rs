//! Shared-PW-Net (Borzillo et al. 2023), the prototype baseline of the paper's Tables 1–3: a
//! prototype network trained by *imitation* of a pre-trained black-box agent (here one of our
//! SAC checkpoints, the teacher), with prototypes shared across the action outputs and selected
//! automatically (ProtoPool, Rymarczyk et al. 2022). Its prediction layer is the paper's eq. 9,
//! a linear map from the similarities to the actions, exported as `algo = "shared_pw_net"` with
//! `actor.prediction.weight` [A, K]. The other prediction layer, `--hp prediction_layer=mixture`,
//! trains ProtoSAC's eq. 10–11 mixture by imitation instead and is exported as
//! `algo = "mixture_imitation"`: a variant of ours, not the paper's baseline.
//! docs/shared-pw-net.md says what differs from the original method and why.
//!
//! The pieces, in the order [`distill`] runs them:
//! - [`collect`]: run the teacher (deterministic, half of the episodes with exploration noise
//!   for coverage) and label every visited state with the teacher's deterministic action and
//!   its standard deviation;
//! - the encoder: the teacher's frozen actor MLP `latent_pi` (ReLU after each layer, as PW-Net
//!   reuses the black box's encoder), then a learned projection to H dimensions ending in
//!   `layernorm_tanh` (the activation of ProtoSAC's f_s: it keeps distances of order 1, where
//!   eq. 8 discriminates);
//! - a *pool* of M prototypes and K *slots* (ProtoPool): slot k picks one pool prototype by a
//!   straight-through Gumbel-softmax over learnable logits ([`gumbel_softmax`]), hard one-hot in
//!   the forward pass, with the temperature annealed ([`anneal_temperature`]); the slots are
//!   shared by every action dimension;
//! - the prediction layer ([`PredictionLayer`]): eq. 9, a = tanh(W sim(z, p̃)) with W [A, K]
//!   and no bias (PW-Net's), squashed by tanh as the SAC teacher squashes its mean; or the
//!   mixture, per slot τ_k ≥ 0, μ_k and σ_k (fitted to the teacher's std), a = tanh(Σ P_k μ_k);
//! - losses: imitation (MSE to the teacher's action in [-1, 1], the unit of the paper's
//!   fidelity), cluster (every state close to some slot prototype), separation (distinct slot
//!   prototypes at least a margin apart), ProtoPool's slot orthogonality (slots pick different
//!   prototypes) and, for the mixture, a σ fit;
//! - every `project_every` epochs and at the end, ProtoPNet's projection: each pool prototype
//!   moves onto the nearest unclaimed encoded training state ([`SharedPwNet::project`]);
//! - after the last projection, ProtoPNet's last-layer stage: the slots are fixed to their
//!   argmax and only the prediction layer is trained (prototypes and encoder frozen, so they
//!   stay real states: drift 0);
//! - export: one entry per slot (the prototypes the slots selected; the rest of the pool is
//!   dropped), with the source state each was projected onto.

mod collect;
mod export;
mod losses;
mod net;
mod slots;
mod train;

pub use crate::explain::config::distill::{DistillHyperparams, DistillInfo, PredictionLayer};
pub use collect::{collect, teacher_agreement, DistillData, Teacher};
pub use losses::{cluster_loss, imitation_loss, separation_loss, sigma_loss, slot_orthogonality_loss};
pub use net::{Projection, SharedPwNet, StudentOutput};
pub use slots::{anneal_temperature, gumbel_noise, gumbel_softmax};
pub use train::{distill, DistillOptions, DistillSummary, EpochStats};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overrides_parse_and_refuse_unknown_keys() {
        let mut hp = DistillHyperparams::default();
        hp.apply_overrides(&["pool_size=32".into(), "projection_arch=[64]".into()]).unwrap();
        assert_eq!(hp.pool_size, 32);
        assert_eq!(hp.projection_arch, vec![64]);
        assert!(hp.apply_overrides(&["no_such=1".into()]).is_err());
        assert!(hp.apply_overrides(&["pool_size".into()]).is_err());
        hp.pool_size = 2;
        assert!(hp.validate().is_err());
    }
}
