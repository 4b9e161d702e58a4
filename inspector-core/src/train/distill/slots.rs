//! ProtoPool's slot assignment: Gumbel noise, the (straight-through) Gumbel-softmax and its
//! temperature schedule.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::Gumbel;
use tch::{Device, Kind, Tensor};

/// Gumbel(0, 1) noise of `shape` from `rng` (rand_distr's g = −log(−log u), u ~ U(0, 1]).
pub fn gumbel_noise(shape: [i64; 2], rng: &mut ChaCha8Rng, device: Device) -> Tensor {
    let n = (shape[0] * shape[1]) as usize;
    let gumbel = Gumbel::new(0.0, 1.0).expect("scale 1 is positive");
    let g: Vec<f32> = (0..n).map(|_| rng.sample::<f64, _>(gumbel) as f32).collect();
    Tensor::from_slice(&g).view(shape).to_device(device)
}

/// Gumbel-softmax over the last dimension with ProtoPool's scaling (Rymarczyk et al. 2022,
/// supplement): y = softmax(logits / t + g). Unlike Jang et al.'s softmax((logits + g) / t),
/// the noise counts less as t falls, so annealing t makes the assignment settle on
/// argmax(logits) (at t = 1 both are the same). With `hard`, the forward value is the one-hot
/// of argmax y exactly and the gradient is that of the soft y (straight-through:
/// one_hot + (y − y.detach())), so a slot's prototype is always one pool prototype, never a
/// blend, and the trained function is the exported one.
pub fn gumbel_softmax(logits: &Tensor, gumbel: &Tensor, temperature: f64, hard: bool) -> Tensor {
    let soft = (logits / temperature + gumbel).softmax(-1, Kind::Float);
    if !hard {
        return soft;
    }
    let one_hot = soft.zeros_like().scatter_value(-1, &soft.argmax(-1, true), 1.0);
    one_hot + (&soft - soft.detach())
}

/// The Gumbel temperature of joint epoch `epoch` (0-based) of `epochs`: geometric from
/// `start` (first epoch) to `end` (last epoch), t_e = start·(end/start)^(e/(E−1)).
pub fn anneal_temperature(epoch: usize, epochs: usize, start: f64, end: f64) -> f64 {
    if epochs <= 1 {
        return end;
    }
    let f = (epoch.min(epochs - 1)) as f64 / (epochs - 1) as f64;
    start * (end / start).powf(f)
}
