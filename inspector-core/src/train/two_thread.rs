//! The machinery of the two-thread updates that SAC (`sac/parallel_update.rs`) and ProtoSAC
//! (`protosac/parallel_update.rs`) share: a pool of two threads that each run torch ops on one
//! intra-op thread, `join` with autograd off, Adam in two halves, and the twin critics'
//! hand-written forward and backward passes (policy/dense_stack.rs). Why this is faster than
//! autograd on a small CPU: docs/training-speed.md, "The two-thread updates".

use crate::policy::dense_stack::{DenseStack, Trace};
use crate::runtime::set_torch_threads_of_this_thread;
use crate::train::bellman::critic_member_loss_and_grad;
use crate::train::flat_adam::AdamSlice;
use std::sync::Arc;
use tch::{Kind, Tensor};

/// At most this many pool threads: one per critic.
const MAX_WORKERS: i32 = 2;

/// The update's thread pool, started on the first update (an agent loaded only to act starts
/// no threads).
pub(crate) struct UpdatePool {
    pool: Option<Arc<rayon::ThreadPool>>,
    /// Torch's intra-op thread count when the agent was made: the pool's size comes from it,
    /// not from the training loop's thread, which runs on one (`runtime::OneTorchThread`).
    torch_threads: i32,
}

impl UpdatePool {
    pub(crate) fn new() -> Self {
        Self { pool: None, torch_threads: tch::get_num_threads().max(1) }
    }

    /// The pool: min(n, 2) threads for n torch threads, each running torch ops on n / 2
    /// threads of its own (so one each on 2 cores; more cores than that were not measured).
    /// `None` if it could not start (the caller then runs the autograd update).
    pub(crate) fn get(&mut self) -> Option<Arc<rayon::ThreadPool>> {
        if self.pool.is_none() {
            let workers = self.torch_threads.min(MAX_WORKERS);
            let per_worker = (self.torch_threads / workers).max(1);
            self.pool = rayon::ThreadPoolBuilder::new()
                .num_threads(workers as usize)
                .thread_name(|i| format!("update-{i}"))
                .start_handler(move |_| set_torch_threads_of_this_thread(per_worker))
                .build()
                .ok()
                .map(Arc::new);
        }
        self.pool.clone()
    }
}

/// `rayon::join` with autograd off on both threads (grad mode is thread-local).
pub(crate) fn join<RA: Send, RB: Send>(
    a: impl FnOnce() -> RA + Send,
    b: impl FnOnce() -> RB + Send,
) -> (RA, RB) {
    rayon::join(|| tch::no_grad(a), || tch::no_grad(b))
}

/// Runs Adam slices on both threads.
pub(crate) fn run_in_parallel(mut parts: Vec<AdamSlice>) {
    let second = parts.pop();
    let first = parts.pop();
    join(move || first.map(AdamSlice::run), move || second.map(AdamSlice::run));
}

/// Views of the twin critics, their targets and the critics' gradient buffer, one
/// [`DenseStack`] per member.
pub(crate) struct TwinViews {
    pub critics: [DenseStack; 2],
    pub targets: [DenseStack; 2],
    pub grads: [DenseStack; 2],
}

impl TwinViews {
    fn handles(stacks: &[DenseStack; 2]) -> [DenseStack; 2] {
        [stacks[0].handles(), stacks[1].handles()]
    }

    /// min_i Q̄_i(x') of both target critics, one on each thread.
    pub(crate) fn target_min_q(&self, x_next: Tensor) -> Tensor {
        let [t0, t1] = Self::handles(&self.targets);
        let xa = x_next.shallow_clone();
        let (q0, q1) = join(move || t0.forward(&xa), move || t1.forward(&x_next));
        q0.minimum(&q1)
    }

    /// L_Q = Σ_i ½ mean (Q_i(x) − y)² (eq. 5): writes both critics' parameter gradients into
    /// `grads`, one critic on each thread; returns L_Q and, with `input_grad`, ∂L_Q/∂x (summed
    /// over the two critics, for an encoder that feeds them).
    pub(crate) fn critic_step(&self, x: Tensor, y: Tensor, input_grad: bool) -> (f64, Option<Tensor>) {
        let [c0, c1] = Self::handles(&self.critics);
        let [g0, g1] = Self::handles(&self.grads);
        let (xa, ya) = (x.shallow_clone(), y.shallow_clone());
        let ((l0, dx0), (l1, dx1)) = join(
            move || member_step(&c0, &g0, &xa, &ya, input_grad),
            move || member_step(&c1, &g1, &x, &y, input_grad),
        );
        (l0 + l1, dx0.zip(dx1).map(|(a, b)| a + b))
    }

    /// min_i Q_i(x_π) and ∂(−mean_B min_i Q_i)/∂ of the last `tail` columns of x_π (the
    /// action's), with the critics frozen (no weight gradients): the actor's gradient from
    /// L_π (eq. 6). Each critic's backward runs over the rows where it is the minimum only;
    /// ties share the gradient evenly, as torch's amin backward does.
    pub(crate) fn min_q_and_tail_grad(&self, x_pi: Tensor, tail: i64) -> (Tensor, Tensor) {
        let b = x_pi.size()[0];
        let [c0, c1] = Self::handles(&self.critics);
        let (xa, xb) = (x_pi.shallow_clone(), x_pi.shallow_clone());
        let ((q0, trace0), (q1, trace1)) =
            join(move || c0.forward_traced(&xa), move || c1.forward_traced(&xb));
        let min_q = q0.minimum(&q1);
        let (m0, m1) = (q0.eq_tensor(&min_q).to_kind(Kind::Float), q1.eq_tensor(&min_q).to_kind(Kind::Float));
        let share = (&m0 + &m1).reciprocal() * (-1.0 / b as f64);
        let (w0, w1) = (m0 * &share, m1 * share);
        let [c0, c1] = Self::handles(&self.critics);
        let (xa, xb) = (x_pi.shallow_clone(), x_pi);
        let (g0, g1) = join(
            move || weighted_tail_grad(&c0, &trace0, &w0, &xa, tail),
            move || weighted_tail_grad(&c1, &trace1, &w1, &xb, tail),
        );
        (min_q, g0 + g1)
    }
}

/// Critic i's forward and backward on x against y: writes ∂L_Q/∂θ_i, returns its loss and,
/// with `input_grad`, ∂L_Q/∂x.
fn member_step(
    critic: &DenseStack,
    grads: &DenseStack,
    x: &Tensor,
    y: &Tensor,
    input_grad: bool,
) -> (f64, Option<Tensor>) {
    let (q, trace) = critic.forward_traced(x);
    let (loss, g) = critic_member_loss_and_grad(&q, y);
    (loss, critic.backward(&trace, &g, Some(&grads.layers), input_grad, false))
}

/// w_i ∂Q_i/∂x for the rows where w_i ≠ 0 (the critic frozen), its last `tail` columns,
/// scattered into [B, tail]: a backward pass over only the rows where this critic is the
/// minimum. `trace` is the forward pass on `x`.
fn weighted_tail_grad(critic: &DenseStack, trace: &Trace, w: &Tensor, x: &Tensor, tail: i64) -> Tensor {
    let rows = w.squeeze_dim(1).nonzero().squeeze_dim(1);
    let mut out = Tensor::zeros([x.size()[0], tail], (Kind::Float, x.device()));
    if rows.size()[0] > 0 {
        let g = w.index_select(0, &rows);
        let dx =
            critic.backward(&trace.rows(&rows), &g, None, true, false).expect("input gradient requested");
        let _ = out.index_copy_(0, &rows, &dx.narrow(1, x.size()[1] - tail, tail));
    }
    out
}
