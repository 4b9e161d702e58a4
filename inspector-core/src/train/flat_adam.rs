//! Adam over a group of parameters that share one flat storage.
//!
//! A SAC update runs two Adam steps over 6–10 parameter tensors each; torch's per-tensor Adam
//! costs ~8 kernel launches per tensor plus a zero_grad, which on a 2-core CPU is a visible
//! share of an update. Here the parameters are re-pointed (`set_data`) into one flat buffer,
//! gradients come from `run_backward` (no `.grad` to zero, and autograd computes only what
//! these parameters need, so frozen critics cost no weight gradients), and one Adam step is a
//! handful of ops over the whole buffer. The math is `torch.optim.Adam`'s (β = 0.9, 0.999,
//! ε = 1e-8, no weight decay), and the moments are plain tensors, so checkpoints can store them
//! and `--resume` continues the optimiser exactly.

use crate::error::{CoreError, Result};
#[cfg(test)]
use tch::Kind;
use tch::Tensor;

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const EPS: f64 = 1e-8;

/// Parameters whose storage is one flat buffer, in a fixed order.
pub struct FlatParams {
    pub params: Vec<Tensor>,
    pub flat: Tensor,
}

impl FlatParams {
    /// Moves `params` (in this order) into one flat buffer; every handle to them (VarStore,
    /// layers) sees the new storage.
    pub fn new(mut params: Vec<Tensor>) -> Self {
        let flat = tch::no_grad(|| {
            let parts: Vec<Tensor> = params.iter().map(|p| p.detach().flatten(0, -1)).collect();
            Tensor::cat(&parts, 0)
        });
        let mut offset = 0;
        for p in params.iter_mut() {
            let n = p.numel() as i64;
            let shape = p.size();
            p.set_data(&flat.narrow(0, offset, n).view(shape.as_slice()));
            offset += n;
        }
        Self { params, flat }
    }

    pub fn numel(&self) -> i64 {
        self.flat.size()[0]
    }

    /// A zeroed buffer laid out as this group (a view per parameter, same shapes): where the
    /// hand-differentiated update writes gradients.
    pub fn zeros_like(&self) -> FlatParams {
        let flat = self.flat.detach().zeros_like();
        let mut offset = 0;
        let params = self
            .params
            .iter()
            .map(|p| {
                let n = p.numel() as i64;
                let view = flat.narrow(0, offset, n).view(p.size().as_slice());
                offset += n;
                view
            })
            .collect();
        FlatParams { params, flat }
    }

    /// New handles to the same storage (to move into another thread).
    pub fn handles(&self) -> FlatParams {
        FlatParams {
            params: self.params.iter().map(|p| p.shallow_clone()).collect(),
            flat: self.flat.shallow_clone(),
        }
    }

    /// Polyak averaging θ' ← (1 − τ) θ' + τ θ over the whole buffer (SB3 `polyak_update`).
    pub fn polyak_update_from(&self, online: &FlatParams, tau: f64) {
        if let Some([t, o]) = cpu_f32_slices([&self.flat, &online.flat]) {
            // SAFETY: two distinct contiguous f32 CPU buffers of one length (a target and its
            // online network), not written elsewhere while this runs.
            unsafe { fused::polyak(t, o, tau as f32) };
            return;
        }
        tch::no_grad(|| {
            let _ = self.flat.shallow_clone().lerp_(&online.flat, tau);
        });
    }
}

pub struct FlatAdam {
    pub group: FlatParams,
    pub lr: f64,
    exp_avg: Tensor,
    exp_avg_sq: Tensor,
    step: i64,
}

impl FlatAdam {
    pub fn new(group: FlatParams, lr: f64) -> Self {
        let exp_avg = group.flat.zeros_like();
        let exp_avg_sq = group.flat.zeros_like();
        Self { group, lr, exp_avg, exp_avg_sq, step: 0 }
    }

    /// Gradients of `loss` with respect to the group, then one Adam step.
    pub fn backward_step(&mut self, loss: &Tensor) {
        let grads = Tensor::run_backward(&[loss], &self.group.params, false, false);
        self.step_with_grads(&grads);
    }

    /// One Adam step with the gradients of the group's parameters, in order (from one
    /// `run_backward` shared by several groups with their own learning rates; undefined = 0).
    pub fn step_with_grads(&mut self, grads: &[Tensor]) {
        // A parameter the loss does not reach (ProtoSAC's σ_i under gSDE) has no gradient.
        let flat: Vec<Tensor> = grads
            .iter()
            .zip(&self.group.params)
            .map(|(g, p)| if g.defined() { g.flatten(0, -1) } else { p.detach().zeros_like().flatten(0, -1) })
            .collect();
        let g = Tensor::cat(&flat, 0);
        self.apply(&g);
    }

    /// One `torch.optim.Adam` step (single-tensor path) with flat gradient `g`.
    fn apply(&mut self, g: &Tensor) {
        for part in self.step_in_parts(g, 1) {
            part.run();
        }
    }

    /// One Adam step, cut into `parts` contiguous slices of the buffer that can run on
    /// parallel threads: Adam is elementwise, so the slices are independent.
    pub fn step_in_parts(&mut self, g: &Tensor, parts: i64) -> Vec<AdamSlice> {
        let n = self.group.numel();
        let chunk = (n + parts - 1) / parts;
        let ranges: Vec<_> =
            (0..parts).map(|k| k * chunk).filter(|&lo| lo < n).map(|lo| lo..(lo + chunk).min(n)).collect();
        self.step_in_ranges(g, &ranges)
    }

    /// One Adam step as slices over the given element ranges of the buffer, which must cover
    /// it without overlap (for a caller that runs parts of the step at different times).
    pub fn step_in_ranges(&mut self, g: &Tensor, ranges: &[std::ops::Range<i64>]) -> Vec<AdamSlice> {
        debug_assert_eq!(ranges.iter().map(|r| r.end - r.start).sum::<i64>(), self.group.numel());
        self.step += 1;
        let slice = |t: &Tensor, r: &std::ops::Range<i64>| t.detach().narrow(0, r.start, r.end - r.start);
        ranges
            .iter()
            .map(|r| AdamSlice {
                param: slice(&self.group.flat, r),
                exp_avg: slice(&self.exp_avg, r),
                exp_avg_sq: slice(&self.exp_avg_sq, r),
                grad: slice(g, r),
                lr: self.lr,
                step: self.step,
            })
            .collect()
    }

    /// The optimiser state for a checkpoint: `{prefix}.exp_avg`, `.exp_avg_sq`, `.step`.
    pub fn state_dict(&self, prefix: &str) -> Vec<(String, Tensor)> {
        vec![
            (format!("{prefix}.exp_avg"), self.exp_avg.detach().copy()),
            (format!("{prefix}.exp_avg_sq"), self.exp_avg_sq.detach().copy()),
            (format!("{prefix}.step"), Tensor::from_slice(&[self.step as f32])),
        ]
    }

    /// Restores the state saved by [`Self::state_dict`]; files without it keep fresh moments.
    pub fn load_state_dict(&mut self, t: &crate::checkpoint::TensorMap, prefix: &str) -> Result<()> {
        let Ok(m) = t.get(&format!("{prefix}.exp_avg")) else {
            return Ok(());
        };
        if m.size() != self.exp_avg.size() {
            return Err(CoreError::checkpoint(
                &t.path,
                format!("{prefix}: optimiser state of another model"),
            ));
        }
        tch::no_grad(|| {
            self.exp_avg.copy_(m);
            if let Ok(v) = t.get(&format!("{prefix}.exp_avg_sq")) {
                self.exp_avg_sq.copy_(v);
            }
        });
        self.step = t.get(&format!("{prefix}.step"))?.double_value(&[0]) as i64;
        Ok(())
    }
}

/// One Adam step over a slice of a [`FlatAdam`]'s buffer (views of the parameters, the moments
/// and the gradient).
pub struct AdamSlice {
    param: Tensor,
    exp_avg: Tensor,
    exp_avg_sq: Tensor,
    grad: Tensor,
    lr: f64,
    step: i64,
}

impl AdamSlice {
    pub fn run(mut self) {
        let bias_correction1 = 1.0 - BETA1.powi(self.step as i32);
        let bias_correction2 = 1.0 - BETA2.powi(self.step as i32);
        if let Some([param, exp_avg, exp_avg_sq, grad]) =
            cpu_f32_slices([&self.param, &self.exp_avg, &self.exp_avg_sq, &self.grad])
        {
            // SAFETY: four distinct contiguous f32 CPU buffers of one length (`cpu_f32_slices`),
            // which this slice alone touches while it runs (the parts of a step are disjoint).
            let c = AdamConsts::new(self.lr, bias_correction1, bias_correction2);
            unsafe { fused::adam(param, exp_avg, exp_avg_sq, grad, &c) };
            return;
        }
        tch::no_grad(|| {
            // m ← β1 m + (1 − β1) g and v ← β2 v + (1 − β2) g², as lerps (torch uses lerp_ for m).
            let _ = self.exp_avg.lerp_(&self.grad, 1.0 - BETA1);
            let _ = self.exp_avg_sq.lerp_(&self.grad.square(), 1.0 - BETA2);
            let denom = (self.exp_avg_sq.sqrt() / bias_correction2.sqrt()) + EPS;
            let _ = self.param.addcdiv_(&(&self.exp_avg * (-self.lr / bias_correction1)), &denom);
        });
    }
}

/// Adam's per-step constants in float32, as torch's kernels apply them to float tensors.
struct AdamConsts {
    one_minus_beta1: f32,
    one_minus_beta2: f32,
    /// −lr / (1 − β1ᵗ).
    step_size: f32,
    /// √(1 − β2ᵗ).
    bias_correction2_sqrt: f32,
    eps: f32,
}

impl AdamConsts {
    fn new(lr: f64, bias_correction1: f64, bias_correction2: f64) -> Self {
        Self {
            one_minus_beta1: (1.0 - BETA1) as f32,
            one_minus_beta2: (1.0 - BETA2) as f32,
            step_size: (-lr / bias_correction1) as f32,
            bias_correction2_sqrt: bias_correction2.sqrt() as f32,
            eps: EPS as f32,
        }
    }
}

/// Raw views of tensors that are contiguous float32 buffers on the CPU, all of one length;
/// `None` otherwise (CUDA, another dtype), where the torch ops run instead.
fn cpu_f32_slices<const N: usize>(ts: [&Tensor; N]) -> Option<[(*mut f32, usize); N]> {
    let n = ts[0].numel();
    let ok = ts.iter().all(|t| {
        t.device() == tch::Device::Cpu && t.kind() == tch::Kind::Float && t.is_contiguous() && t.numel() == n
    });
    ok.then(|| ts.map(|t| (t.data_ptr() as *mut f32, n)))
}

/// The optimiser's elementwise passes as single loops over the flat buffers, in place of
/// torch's six kernels over the whole buffer per step (lerp, square, lerp, sqrt, div, addcdiv
/// and a temporary each): a 2-core profile of SAC on Pendulum-v1 had those kernels at ~18% of
/// the CPU time (docs/training-speed.md, "Adam and Polyak in one pass"). tch 0.26 does not bind
/// torch's own fused CPU Adam (`_fused_adam_`). The loops are compiled for AVX-512 and for
/// AVX2 + FMA and chosen at run time, so one binary is fast on Intel and AMD.
mod fused {
    use super::AdamConsts;

    /// # Safety
    /// Each pair is a live f32 buffer of the given length; the four do not overlap.
    pub(super) unsafe fn adam(
        p: (*mut f32, usize),
        m: (*mut f32, usize),
        v: (*mut f32, usize),
        g: (*mut f32, usize),
        c: &AdamConsts,
    ) {
        let n = p.1;
        let (p, m, v) = unsafe {
            (
                std::slice::from_raw_parts_mut(p.0, n),
                std::slice::from_raw_parts_mut(m.0, n),
                std::slice::from_raw_parts_mut(v.0, n),
            )
        };
        let g = unsafe { std::slice::from_raw_parts(g.0 as *const f32, n) };
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return unsafe { adam_avx512(p, m, v, g, c) };
            }
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                return unsafe { adam_avx2(p, m, v, g, c) };
            }
        }
        adam_loop(p, m, v, g, c)
    }

    /// torch's float32 Adam step (single-tensor path): m ← m + (1 − β1)(g − m),
    /// v ← v + (1 − β2)(g² − v) (its lerps, weight < 0.5), θ ← θ + step_size · m / (√v / √bc2 + ε).
    #[inline(always)]
    fn adam_loop(p: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32], c: &AdamConsts) {
        for (((p, m), v), &g) in p.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()).zip(g) {
            *m += c.one_minus_beta1 * (g - *m);
            *v += c.one_minus_beta2 * (g * g - *v);
            let denom = v.sqrt() / c.bias_correction2_sqrt + c.eps;
            *p += (*m * c.step_size) / denom;
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn adam_avx512(p: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32], c: &AdamConsts) {
        adam_loop(p, m, v, g, c)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn adam_avx2(p: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32], c: &AdamConsts) {
        adam_loop(p, m, v, g, c)
    }

    /// θ' ← θ' + τ(θ − θ') (torch's lerp for τ < 0.5; SB3 `polyak_update`).
    /// # Safety
    /// Both are live f32 buffers of the given length that do not overlap.
    pub(super) unsafe fn polyak(target: (*mut f32, usize), online: (*mut f32, usize), tau: f32) {
        let n = target.1;
        let (t, o) = unsafe {
            (
                std::slice::from_raw_parts_mut(target.0, n),
                std::slice::from_raw_parts(online.0 as *const f32, n),
            )
        };
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return unsafe { polyak_avx512(t, o, tau) };
            }
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                return unsafe { polyak_avx2(t, o, tau) };
            }
        }
        polyak_loop(t, o, tau)
    }

    #[inline(always)]
    fn polyak_loop(t: &mut [f32], o: &[f32], tau: f32) {
        for (t, &o) in t.iter_mut().zip(o) {
            *t += tau * (o - *t);
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn polyak_avx512(t: &mut [f32], o: &[f32], tau: f32) {
        polyak_loop(t, o, tau)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn polyak_avx2(t: &mut [f32], o: &[f32], tau: f32) {
        polyak_loop(t, o, tau)
    }
}

impl std::fmt::Debug for FlatAdam {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "FlatAdam({} params, step {})", self.group.numel(), self.step)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::nn::{self, OptimizerConfig};

    /// Same MLP, same data: FlatAdam and torch's Adam (through tch) stay together.
    #[test]
    fn matches_torch_adam() {
        let build = |seed: i64| {
            tch::manual_seed(seed);
            let vs = nn::VarStore::new(tch::Device::Cpu);
            let mlp = crate::policy::mlp::Mlp::new(&vs.root(), 3, &[16, 2], false);
            (vs, mlp)
        };
        let (vs_a, mlp_a) = build(1);
        let (vs_b, mlp_b) = build(1);
        let mut torch_adam = nn::Adam::default().build(&vs_a, 1e-2).unwrap();
        let params: Vec<Tensor> =
            mlp_b.layers.iter().flat_map(|l| [l.weight.shallow_clone(), l.bias.shallow_clone()]).collect();
        let mut flat = FlatAdam::new(FlatParams::new(params), 1e-2);
        let _ = &vs_b;
        let x = Tensor::randn([32, 3], (Kind::Float, tch::Device::Cpu));
        for _ in 0..25 {
            torch_adam.backward_step(&mlp_a.forward(&x).square().mean(Kind::Float));
            flat.backward_step(&mlp_b.forward(&x).square().mean(Kind::Float));
        }
        for (la, lb) in mlp_a.layers.iter().zip(&mlp_b.layers) {
            let d = (&la.weight - &lb.weight).abs().max().double_value(&[]);
            assert!(d < 1e-5, "weights differ by {d}");
        }
        // The layers' own handles see the flat storage that the optimiser updates.
        assert!(mlp_b.layers[0].weight.data_ptr() == flat.group.flat.data_ptr());

        // A parameter the loss does not use gets a zero gradient instead of breaking the step.
        let unused = Tensor::zeros([3], (Kind::Float, tch::Device::Cpu)).set_requires_grad(true);
        let used = Tensor::ones([2], (Kind::Float, tch::Device::Cpu)).set_requires_grad(true);
        let mut opt = FlatAdam::new(FlatParams::new(vec![used.shallow_clone(), unused.shallow_clone()]), 0.1);
        opt.backward_step(&(&used * 2.0).sum(Kind::Float));
        assert_eq!(Vec::<f32>::try_from(&unused).unwrap(), vec![0.0; 3]);
        assert!(used.double_value(&[0]) < 1.0);
    }
}
