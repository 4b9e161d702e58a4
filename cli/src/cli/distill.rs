//! `protosac distill`: distils a SAC checkpoint (the teacher) into a Shared-PW-Net prototype
//! model (Borzillo et al. 2023) by imitation, writes `DIR/agent.safetensors` (algo
//! `shared_pw_net`: prototypes and eq. 9's linear prediction layer; or with
//! `--prediction-layer mixture`, algo `mixture_imitation`: ProtoSAC's eq. 10–11 tensors) and
//! `DIR/distill.json`, then evaluates student and teacher on the same episodes. Method and differences from the original:
//! docs/shared-pw-net.md; the work is `inspector_core::train::distill`.

use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use inspector_core::device::parse_device;
use inspector_core::eval::evaluate;
use inspector_core::explain::{fidelity, Model};
use inspector_core::train::distill::{
    distill, teacher_agreement, DistillHyperparams, DistillOptions, PredictionLayer, Teacher,
};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct DistillArgs {
    /// The SAC checkpoint to imitate.
    #[arg(long)]
    pub teacher: PathBuf,
    /// Output directory (agent.safetensors, distill.json).
    #[arg(long)]
    pub out: PathBuf,
    /// States to collect with the teacher (default 10000).
    #[arg(long)]
    pub states: Option<usize>,
    /// Epochs of joint training (default 60; the last-layer stage adds `head_epochs`).
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Prototypes of the model, i.e. ProtoPool slots K (default 10).
    #[arg(long)]
    pub prototypes: Option<i64>,
    /// Prototypes in the pool the slots choose from (default 2 × --prototypes).
    #[arg(long)]
    pub pool: Option<i64>,
    /// The prediction layer: `linear` (eq. 9, the paper's Shared-PW-Net) or `mixture`
    /// (ProtoSAC's eq. 10–11 by imitation, exported as `mixture_imitation`).
    #[arg(long, value_enum, default_value_t = Layer::Linear)]
    pub prediction_layer: Layer,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Any other distillation setting, e.g. `--hp latent_dim=32` or `--hp projection_arch=[64]`
    /// (repeatable; keys in docs/shared-pw-net.md).
    #[arg(long = "hp", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Deterministic episodes to evaluate student and teacher on afterwards (0: skip).
    #[arg(long, default_value_t = 10)]
    pub eval_episodes: usize,
    #[arg(long, default_value = "cpu")]
    pub device: String,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Layer {
    Linear,
    Mixture,
}

/// The settings: defaults, then the flags, then `--hp`.
pub fn hyperparams(a: &DistillArgs) -> Result<DistillHyperparams> {
    let mut hp = DistillHyperparams {
        prediction_layer: match a.prediction_layer {
            Layer::Linear => PredictionLayer::Linear,
            Layer::Mixture => PredictionLayer::Mixture,
        },
        ..DistillHyperparams::default()
    };
    if let Some(n) = a.states {
        hp.states = n;
    }
    if let Some(e) = a.epochs {
        hp.epochs = e;
    }
    if let Some(k) = a.prototypes {
        hp.n_prototypes = k;
        hp.pool_size = 2 * k;
    }
    if let Some(m) = a.pool {
        hp.pool_size = m;
    }
    hp.apply_overrides(&a.overrides)?;
    hp.validate()?;
    Ok(hp)
}

pub fn run(a: DistillArgs) -> Result<()> {
    let hp = hyperparams(&a)?;
    let device = parse_device(&a.device)?;
    let total = (hp.epochs + hp.head_epochs) as u64;
    eprintln!(
        "distilling {} into {} ({:?} prediction layer, {} prototypes, pool {}) from {} states, seed {}, into {}",
        a.teacher.display(),
        hp.prediction_layer.algo(),
        hp.prediction_layer,
        hp.n_prototypes,
        hp.pool_size,
        hp.states,
        a.seed,
        a.out.display()
    );
    let bar = ProgressBar::new(total).with_style(
        ProgressStyle::with_template("{spinner} [{bar:30}] {pos}/{len} epochs  ETA {eta}  {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let opts = DistillOptions {
        teacher: a.teacher.clone(),
        out_dir: a.out.clone(),
        seed: a.seed,
        hyperparams: hp,
        device,
    };
    let summary = distill(&opts, &mut |s| {
        bar.inc(1);
        let val = s.val_mse.map(|v| format!(" val {v:.4}")).unwrap_or_default();
        bar.set_message(format!(
            "{} mse {:.4}{val}, {} distinct",
            s.stage, s.train_mse, s.distinct_prototypes
        ));
        if s.projected {
            bar.println(format!("epoch {}: pool projected onto training states", s.epoch + 1));
        }
    })?;
    bar.finish_and_clear();
    let i = &summary.info;
    println!(
        "distilled {} states ({} episodes) in {:.1} s, {} gradient steps; checkpoint {}",
        i.collected_states,
        i.collection_episodes,
        summary.seconds,
        i.gradient_steps,
        summary.checkpoint.display()
    );
    println!(
        "imitation MSE (actions in [-1, 1]): train {:.5}{}; {} prototypes, {} distinct",
        i.train_mse,
        i.val_mse.map(|v| format!(", held-out {v:.5}")).unwrap_or_default(),
        i.slot_assignment.len(),
        i.distinct_prototypes
    );
    if a.eval_episodes > 0 {
        let env = inspector_core::checkpoint::read_config(&summary.checkpoint)?.env_id;
        let student = Model::load(&summary.checkpoint)?;
        let teacher = Teacher::load(&a.teacher, device)?;
        let (s, agreement) = teacher_agreement(&student, &teacher, &env, a.eval_episodes, 0)?;
        let t = evaluate(&teacher, &env, a.eval_episodes, 0)?;
        let f = fidelity::fidelity(&student, a.eval_episodes, 0)?;
        println!(
            "eval over {} episodes (seeds 0..): student {:.2} ± {:.2}, teacher {:.2} ± {:.2}",
            a.eval_episodes, s.mean, s.std, t.mean, t.std
        );
        println!(
            "on the student's states: MSE to the teacher {agreement:.5}; fidelity (Table 3) {:.4} ± {:.4}",
            f.fidelity.mean, f.fidelity.std
        );
    }
    Ok(())
}
