//! An MLP (dense layers with ReLU between them and a linear output) evaluated without
//! autograd, with its backward pass written out, as views of the networks' own parameters:
//! the pieces the two-thread SAC update (`train/sac/parallel_update.rs`) runs in parallel.
//! The backward's formulas: docs/training-speed.md, "An MLP with its backward written out".

use tch::{Kind, Tensor};

/// One layer z = x·w + b: `w` [in, out], `b` [out] or [1, out]. For gradients: the same
/// shapes, views into a gradient buffer.
#[derive(Debug)]
pub struct Dense {
    pub w: Tensor,
    pub b: Tensor,
}

impl Dense {
    /// A layer over a PyTorch `nn.Linear`'s `weight` [out, in] and `bias` [out] (views,
    /// detached from autograd).
    pub fn from_linear(weight: &Tensor, bias: &Tensor) -> Self {
        Self { w: weight.detach().tr(), b: bias.detach() }
    }

    /// New handles to the same tensors (to move into another thread).
    pub fn handles(&self) -> Self {
        Self { w: self.w.shallow_clone(), b: self.b.shallow_clone() }
    }

    fn forward(&self, x: &Tensor) -> Tensor {
        self.b.addmm(x, &self.w)
    }
}

/// Dense layers with ReLU after all but the last.
#[derive(Debug)]
pub struct DenseStack {
    pub layers: Vec<Dense>,
}

/// The input of every layer in a forward pass: what the backward pass needs.
#[derive(Debug)]
pub struct Trace {
    inputs: Vec<Tensor>,
}

impl Trace {
    /// The trace of the rows `index` only (a backward pass for those rows).
    pub fn rows(&self, index: &Tensor) -> Trace {
        Trace { inputs: self.inputs.iter().map(|x| x.index_select(0, index)).collect() }
    }
}

impl DenseStack {
    /// Layers over `nn.Linear` parameters given as (weight [out, in], bias [out]) pairs in
    /// order; also builds gradient views from a buffer laid out as those parameters.
    pub fn from_linear_params(params: &[Tensor]) -> Self {
        Self { layers: params.chunks(2).map(|p| Dense::from_linear(&p[0], &p[1])).collect() }
    }

    pub fn handles(&self) -> Self {
        Self { layers: self.layers.iter().map(Dense::handles).collect() }
    }

    /// The output, keeping no trace (a pass that needs no backward).
    pub fn forward(&self, x: &Tensor) -> Tensor {
        self.run(x, None)
    }

    /// The output and the trace for [`Self::backward`].
    pub fn forward_traced(&self, x: &Tensor) -> (Tensor, Trace) {
        let mut inputs = Vec::with_capacity(self.layers.len());
        let out = self.run(x, Some(&mut inputs));
        (out, Trace { inputs })
    }

    /// The forward pass; each layer's input goes into `inputs` when given.
    fn run(&self, x: &Tensor, mut inputs: Option<&mut Vec<Tensor>>) -> Tensor {
        let last = self.layers.len() - 1;
        let mut h = x.shallow_clone();
        for (k, layer) in self.layers.iter().enumerate() {
            let z = layer.forward(&h);
            if let Some(inputs) = inputs.as_mut() {
                inputs.push(h);
            }
            h = if k < last { z.relu() } else { z };
        }
        h
    }

    /// Backward from `g_out` = ∂L/∂output through the pass recorded in `trace`.
    ///
    /// - `grads`: views to write ∂L/∂W_k and ∂L/∂b_k into (overwritten, not accumulated);
    ///   `None` computes no parameter gradients (a frozen network).
    /// - `input_grad`: whether to return ∂L/∂x (else `None`).
    /// - `split`: run each layer's two large GEMMs (∂L/∂W and ∂L/∂x) as a `rayon::join`, for a
    ///   caller inside a thread pool whose other thread would otherwise wait.
    pub fn backward(
        &self,
        trace: &Trace,
        g_out: &Tensor,
        grads: Option<&[Dense]>,
        input_grad: bool,
        split: bool,
    ) -> Option<Tensor> {
        let mut g = g_out.shallow_clone();
        for k in (0..self.layers.len()).rev() {
            let x = &trace.inputs[k];
            let need_dx = k > 0 || input_grad;
            let weight_grads = |g: &Tensor, x: &Tensor, into: &Dense| {
                let _ = x.tr().mm_out(&into.w, g);
                into.b.shallow_clone().copy_(&g.sum_dim_intlist(0, false, Kind::Float));
            };
            let w = &self.layers[k].w;
            let dx = match (grads, need_dx) {
                // A bare rayon::join: nothing here requires grad (detached views), so the other
                // thread's grad mode does not matter.
                (Some(grads), true) if split => {
                    let (gh, xh, into) = (g.shallow_clone(), x.shallow_clone(), grads[k].handles());
                    let (gh2, wh) = (g.shallow_clone(), w.shallow_clone());
                    let ((), dx) =
                        rayon::join(move || weight_grads(&gh, &xh, &into), move || gh2.mm(&wh.tr()));
                    Some(dx)
                }
                (grads, need_dx) => {
                    if let Some(grads) = grads {
                        weight_grads(&g, x, &grads[k]);
                    }
                    need_dx.then(|| g.mm(&w.tr()))
                }
            };
            match dx {
                Some(dx) if k > 0 => g = x.threshold_backward(&dx, 0.0),
                dx => return dx,
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    /// Forward equals the autograd MLP's; backward equals autograd's gradients, with and
    /// without `split`, including ∂L/∂x.
    #[test]
    fn backward_matches_autograd() {
        tch::manual_seed(3);
        let opts = (Kind::Float, Device::Cpu);
        let sizes = [(5, 16), (16, 16), (16, 2)];
        let params: Vec<(Tensor, Tensor)> = sizes
            .iter()
            .map(|&(i, o)| {
                (
                    Tensor::randn([o, i], opts).set_requires_grad(true),
                    Tensor::randn([o], opts).set_requires_grad(true),
                )
            })
            .collect();
        let x = Tensor::randn([7, 5], opts).set_requires_grad(true);
        let g_out = Tensor::randn([7, 2], opts);

        // Autograd reference.
        let mut h = x.shallow_clone();
        for (k, (w, b)) in params.iter().enumerate() {
            h = h.linear(w, Some(b));
            if k + 1 < params.len() {
                h = h.relu();
            }
        }
        let mut wrt: Vec<Tensor> =
            params.iter().flat_map(|(w, b)| [w.shallow_clone(), b.shallow_clone()]).collect();
        wrt.push(x.shallow_clone());
        let reference = Tensor::run_backward(&[(&h * &g_out).sum(Kind::Float)], &wrt, false, false);

        let stack = DenseStack { layers: params.iter().map(|(w, b)| Dense::from_linear(w, b)).collect() };
        for split in [false, true] {
            let (out, trace) = tch::no_grad(|| stack.forward_traced(&x.detach()));
            assert!(out.allclose(&h.detach(), 1e-5, 1e-5, false));
            let grad_params: Vec<(Tensor, Tensor)> =
                params.iter().map(|(w, b)| (w.detach().zeros_like(), b.detach().zeros_like())).collect();
            let grads: Vec<Dense> = grad_params.iter().map(|(w, b)| Dense::from_linear(w, b)).collect();
            let dx = tch::no_grad(|| stack.backward(&trace, &g_out, Some(&grads), true, split)).unwrap();
            for (k, (gw, gb)) in grad_params.iter().enumerate() {
                assert!(gw.allclose(&reference[2 * k], 1e-5, 1e-5, false), "dW{k} (split {split})");
                assert!(gb.allclose(&reference[2 * k + 1], 1e-5, 1e-5, false), "db{k} (split {split})");
            }
            assert!(dx.allclose(&reference[6], 1e-5, 1e-5, false));
        }
        // A frozen network: no parameter gradients, only ∂L/∂x.
        let (_, trace) = tch::no_grad(|| stack.forward_traced(&x.detach()));
        let dx = tch::no_grad(|| stack.backward(&trace, &g_out, None, true, false)).unwrap();
        assert!(dx.allclose(&reference[6], 1e-5, 1e-5, false));
    }
}
