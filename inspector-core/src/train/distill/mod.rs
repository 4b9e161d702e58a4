//! Shared-PW-Net (Borzillo et al. 2023), the prototype baseline of the paper's Tables 1–3: a
//! prototype network trained by imitation of one of our SAC checkpoints, with ProtoPool's
//! slots shared across the action outputs and eq. 9's linear prediction layer
//! (`algo = "shared_pw_net"`; `--hp prediction_layer=mixture` fits eq. 10–11 instead and is
//! exported as `algo = "mixture_imitation"`, a variant of ours). [`distill`] runs `collect`,
//! `slots` + `net` + `losses` in `train`'s two stages, then `export`. Details and what differs
//! from the original: docs/shared-pw-net.md, "The model", "Training" and "What differs".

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
