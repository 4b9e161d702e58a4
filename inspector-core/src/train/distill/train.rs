//! The two-stage training ([`distill`]): joint training with Gumbel slots and periodic
//! projection, then the last layer alone; it writes the checkpoint and `distill.json`.

use super::collect::{collect, Teacher};
use super::export::{export_config, export_tensors};
use super::losses::{cluster_loss, imitation_loss, separation_loss, slot_orthogonality_loss};
use super::net::{encode_rows, index, to_i64, SharedPwNet, EVAL_CHUNK};
use super::slots::{anneal_temperature, gumbel_noise, gumbel_softmax};
use super::{DistillHyperparams, DistillInfo, PredictionLayer};
use crate::checkpoint;
use crate::error::{CoreError, Result};
use crate::train::flat_adam::{FlatAdam, FlatParams};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::path::PathBuf;
use tch::{Device, Kind, Tensor};

/// One epoch's statistics (both stages).
#[derive(Clone, Debug, Serialize)]
pub struct EpochStats {
    /// `joint` or `head` (the last-layer stage).
    pub stage: &'static str,
    /// 0-based, per stage.
    pub epoch: usize,
    pub epochs: usize,
    /// The Gumbel temperature (the joint stage).
    pub temperature: Option<f64>,
    /// Batch means of the total loss and of each term (unweighted).
    pub loss: f64,
    pub imitation: f64,
    pub cluster: f64,
    pub separation: f64,
    pub orthogonality: f64,
    /// The σ fit (mixture only).
    pub sigma: Option<f64>,
    /// Imitation MSE with the noise-free argmax assignment on the training / held-out rows.
    pub train_mse: f64,
    pub val_mse: Option<f64>,
    pub distinct_prototypes: usize,
    /// Whether the pool was projected at the end of this epoch.
    pub projected: bool,
}

pub struct DistillOptions {
    pub teacher: PathBuf,
    pub out_dir: PathBuf,
    pub seed: u64,
    pub hyperparams: DistillHyperparams,
    pub device: Device,
}

/// What [`distill`] wrote and measured.
#[derive(Clone, Debug, Serialize)]
pub struct DistillSummary {
    pub checkpoint: PathBuf,
    pub info: DistillInfo,
    pub epochs: Vec<EpochStats>,
    pub seconds: f64,
}

/// Adam on the body (encoder and prototypes, `learning_rate`) and on the head (`head_learning_rate`)
/// with their own learning rates, from one backward pass.
struct BodyAndHeadAdam {
    slow: FlatAdam,
    fast: FlatAdam,
    params: Vec<Tensor>,
}

impl BodyAndHeadAdam {
    fn new(slow: Vec<Tensor>, slow_lr: f64, fast: Vec<Tensor>, fast_lr: f64) -> Self {
        let slow = FlatAdam::new(FlatParams::new(slow), slow_lr);
        let fast = FlatAdam::new(FlatParams::new(fast), fast_lr);
        let params = slow.group.params.iter().chain(&fast.group.params).map(|p| p.shallow_clone()).collect();
        Self { slow, fast, params }
    }

    fn step(&mut self, loss: &Tensor) {
        let grads = Tensor::run_backward(&[loss], &self.params, false, false);
        let (a, b) = grads.split_at(self.slow.group.params.len());
        self.slow.step_with_grads(a);
        self.fast.step_with_grads(b);
    }
}

/// The data as tensors on the device, plus the train / validation split.
struct DeviceData {
    h: Tensor,
    actions: Tensor,
    stds: Tensor,
    train: Vec<usize>,
    val: Vec<usize>,
}

/// Imitation MSE of the noise-free argmax model on data rows `rows`.
fn hard_mse(net: &SharedPwNet, t: &DeviceData, rows: &[usize]) -> f64 {
    if rows.is_empty() {
        return f64::NAN;
    }
    tch::no_grad(|| {
        let q = net.assignment_matrix();
        let mut sum = 0.0;
        for c in rows.chunks(EVAL_CHUNK as usize) {
            let out = net.forward(&net.encode(&index(&t.h, c)), &q);
            sum += (out.mean.tanh() - index(&t.actions, c)).square().sum(Kind::Float).double_value(&[]);
        }
        sum / (rows.len() * t.actions.size()[1] as usize) as f64
    })
}

fn distinct(assignment: &[i64]) -> usize {
    let mut a = assignment.to_vec();
    a.sort_unstable();
    a.dedup();
    a.len()
}

/// Distils `opts.teacher` into `opts.out_dir/agent.safetensors` (and `distill.json`, the
/// per-epoch statistics); `on_epoch` sees every epoch as it ends.
pub fn distill(opts: &DistillOptions, on_epoch: &mut dyn FnMut(&EpochStats)) -> Result<DistillSummary> {
    let start = std::time::Instant::now();
    let hp = &opts.hyperparams;
    hp.validate()?;
    tch::manual_seed(opts.seed as i64);
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0xd157_111d);
    let teacher = Teacher::load(&opts.teacher, opts.device)?;
    let env_id = teacher.config.env_id.clone();
    let data = collect(&teacher, &env_id, hp, opts.seed)?;
    let (n, od, ad) = (data.len(), data.obs_dim, data.act_dim);

    // The teacher's latent is frozen: computed once for every state.
    let obs = Tensor::from_slice(&data.obs).view([n as i64, od as i64]).to_device(opts.device);
    let h = teacher.latent(&obs);
    let mut perm: Vec<usize> = (0..n).collect();
    perm.shuffle(&mut rng);
    let n_val = (n as f64 * hp.val_fraction) as usize;
    let (mut val, mut train) = (perm[..n_val].to_vec(), perm[n_val..].to_vec());
    val.sort_unstable();
    train.sort_unstable();
    let t = DeviceData {
        h: h.shallow_clone(),
        actions: Tensor::from_slice(&data.actions).view([n as i64, ad as i64]).to_device(opts.device),
        stds: Tensor::from_slice(&data.stds).view([n as i64, ad as i64]).to_device(opts.device),
        train,
        val,
    };

    let mut net = SharedPwNet::new(h.size()[1], ad as i64, hp, opts.device);
    net.init_pool(&encode_rows(&net, &t.h, &t.train), &t.train, &mut rng);
    let (k, m) = (net.n_slots(), net.pool_size());
    let mut stats = Vec::new();
    let mut gradient_steps = 0u64;

    // Stage 1: joint training with Gumbel slots and periodic projection; the prediction
    // layer and the slot logits learn at `head_learning_rate`, the representation at
    // `learning_rate` (μ_i must reach the teacher's saturated actions, |μ| of several units).
    let mut fast = net.head_parameters();
    fast.push(net.slot_logits.shallow_clone());
    let mut opt = BodyAndHeadAdam::new(net.body_parameters(), hp.learning_rate, fast, hp.head_learning_rate);
    let [t0, t1] = hp.gumbel_temperature;
    for epoch in 0..hp.epochs {
        let temperature = anneal_temperature(epoch, hp.epochs, t0, t1);
        let mut order = t.train.clone();
        order.shuffle(&mut rng);
        let mut sums = [0f64; 6];
        let mut batches = 0usize;
        for batch in order.chunks(hp.batch_size) {
            let q = gumbel_softmax(
                &net.slot_logits,
                &gumbel_noise([k, m], &mut rng, opts.device),
                temperature,
                true,
            );
            let assignment = to_i64(&q.detach().argmax(-1, false));
            let z = net.encode(&index(&t.h, batch));
            let out = net.forward(&z, &q);
            let l_imit = imitation_loss(&out.mean.tanh(), &index(&t.actions, batch));
            let l_clst = cluster_loss(&out.distance);
            let l_sep = separation_loss(&net.slot_prototypes(&q), &assignment, hp.separation_margin);
            let l_orth = slot_orthogonality_loss(&net.slot_logits);
            let l_sigma = net.sigma_fit(&out, &index(&t.stds, batch));
            let mut loss = &l_imit
                + &l_clst * hp.cluster_weight
                + &l_sep * hp.separation_weight
                + &l_orth * hp.orthogonality_weight;
            if let Some(l) = &l_sigma {
                loss += l * hp.sigma_weight;
            }
            opt.step(&loss);
            gradient_steps += 1;
            for (s, l) in sums.iter_mut().zip([&loss, &l_imit, &l_clst, &l_sep, &l_orth]) {
                *s += l.double_value(&[]);
            }
            sums[5] += l_sigma.map(|l| l.double_value(&[])).unwrap_or(0.0);
            batches += 1;
        }
        let last = epoch + 1 == hp.epochs;
        let projected = last || (hp.project_every > 0 && (epoch + 1) % hp.project_every == 0);
        if projected {
            net.project(&encode_rows(&net, &t.h, &t.train), &t.train);
        }
        let s =
            epoch_stats("joint", epoch, hp.epochs, Some(temperature), &sums, batches, &net, &t, projected);
        on_epoch(&s);
        stats.push(s);
    }

    // Stage 2: the last layer (W, or τ, μ, σ) with the slots fixed to their argmax and the
    // prototypes and encoder frozen, so the exported prototypes stay projected (ProtoPNet).
    drop(opt);
    let q = net.assignment_matrix();
    let z_train = encode_rows(&net, &t.h, &t.train);
    let protos = tch::no_grad(|| net.slot_prototypes(&q));
    let mut head = FlatAdam::new(FlatParams::new(net.head_parameters()), hp.head_learning_rate);
    for epoch in 0..hp.head_epochs {
        let mut order: Vec<usize> = (0..t.train.len()).collect();
        order.shuffle(&mut rng);
        let mut sums = [0f64; 6];
        let mut batches = 0usize;
        for batch in order.chunks(hp.batch_size) {
            let rows: Vec<usize> = batch.iter().map(|&i| t.train[i]).collect();
            let out = net.predict(&index(&z_train, batch), &protos);
            let l_imit = imitation_loss(&out.mean.tanh(), &index(&t.actions, &rows));
            let l_sigma = net.sigma_fit(&out, &index(&t.stds, &rows));
            let loss = match &l_sigma {
                Some(l) => &l_imit + l * hp.sigma_weight,
                None => l_imit.shallow_clone(),
            };
            head.backward_step(&loss);
            gradient_steps += 1;
            sums[0] += loss.double_value(&[]);
            sums[1] += l_imit.double_value(&[]);
            sums[5] += l_sigma.map(|l| l.double_value(&[])).unwrap_or(0.0);
            batches += 1;
        }
        let s = epoch_stats("head", epoch, hp.head_epochs, None, &sums, batches, &net, &t, false);
        on_epoch(&s);
        stats.push(s);
    }

    let assignment = net.assignment();
    let train_mse = hard_mse(&net, &t, &t.train);
    let val_mse = (!t.val.is_empty()).then(|| hard_mse(&net, &t, &t.val));
    let info = DistillInfo {
        teacher: opts.teacher.display().to_string(),
        teacher_algo: teacher.config.algo,
        teacher_step: teacher.config.step,
        teacher_seed: teacher.config.seed,
        hyperparams: hp.clone(),
        collected_states: n,
        collection_episodes: data.episodes,
        train_states: t.train.len(),
        val_states: t.val.len(),
        gradient_steps,
        train_mse,
        val_mse,
        slot_assignment: assignment.clone(),
        distinct_prototypes: distinct(&assignment),
    };
    let tensors = export_tensors(&net, &teacher, &data, &t.h, &t.train);
    let config = export_config(&teacher, hp, &net, &info, opts.seed, n as u64, gradient_steps);
    let checkpoint = opts.out_dir.join("agent.safetensors");
    checkpoint::save(&checkpoint, &tensors, &config)?;
    let summary = DistillSummary { checkpoint, info, epochs: stats, seconds: start.elapsed().as_secs_f64() };
    let log = opts.out_dir.join("distill.json");
    let json = serde_json::to_vec_pretty(&summary).map_err(|e| CoreError::Invalid(e.to_string()))?;
    checkpoint::write_atomic(&log, &json)?;
    Ok(summary)
}

#[allow(clippy::too_many_arguments)]
fn epoch_stats(
    stage: &'static str,
    epoch: usize,
    epochs: usize,
    temperature: Option<f64>,
    sums: &[f64; 6],
    batches: usize,
    net: &SharedPwNet,
    t: &DeviceData,
    projected: bool,
) -> EpochStats {
    let b = batches.max(1) as f64;
    EpochStats {
        stage,
        epoch,
        epochs,
        temperature,
        loss: sums[0] / b,
        imitation: sums[1] / b,
        cluster: sums[2] / b,
        separation: sums[3] / b,
        orthogonality: sums[4] / b,
        sigma: (net.layer == PredictionLayer::Mixture).then(|| sums[5] / b),
        train_mse: hard_mse(net, t, &t.train),
        val_mse: (!t.val.is_empty()).then(|| hard_mse(net, t, &t.val)),
        distinct_prototypes: distinct(&net.assignment()),
        projected,
    }
}
