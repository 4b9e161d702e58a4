//! SAC's gradient step for vector observations, with its gradients written out by hand and
//! its work split over two threads (the two critics, and the two GEMMs of each layer's
//! backward, are independent), so that an update does not wait in torch's OpenMP barriers.
//! Same math as `SacAgent::update_autograd` (eq. 4–6, SB3's order; a test holds them equal).
//! Details: docs/training-speed.md, "The two-thread SAC update".

use super::SacAgent;
use crate::policy::actor::SacActor;
use crate::policy::critic::TwinCritic;
use crate::policy::dense_stack::{DenseStack, Trace};
use crate::policy::squashed_gaussian::SquashedGaussian;
use crate::train::agent::UpdateStats;
use crate::train::bellman::{critic_member_loss_and_grad, soft_target};
use crate::train::flat_adam::{AdamSlice, FlatParams};
use crate::train::replay_buffer::Batch;
use std::sync::Arc;
use tch::{Device, Kind, Tensor};

/// At most this many pool threads: one per critic.
const MAX_WORKERS: i32 = 2;

/// Views of the agent's networks and its gradient buffers, built once.
pub(super) struct ParallelUpdate {
    /// Built on the first update (an agent loaded only to act starts no threads).
    pool: Option<Arc<rayon::ThreadPool>>,
    actor: DenseStack,
    actor_grads: FlatParams,
    actor_grad_layers: DenseStack,
    critics: [DenseStack; 2],
    targets: [DenseStack; 2],
    critic_grads: FlatParams,
    critic_grad_layers: [DenseStack; 2],
}

impl ParallelUpdate {
    /// `None` where the hand-written gradients do not apply: image observations, gSDE, a
    /// number of critics other than two, or a CUDA device (where one stream runs it all).
    pub(super) fn new(agent: &SacAgent) -> Option<Self> {
        if agent.device != Device::Cpu || agent.critic.n_critics != 2 || agent.critic_features.is_some() {
            return None;
        }
        let actor = agent.actor.dense_stack()?;
        let actor_grads = agent.actor_opt.group.zeros_like();
        let actor_grad_layers = DenseStack::from_linear_params(&actor_grads.params);
        let critic_grads = agent.critic_opt.group.zeros_like();
        let n_layers = agent.critic.weights.len();
        let (gw, gb) = critic_grads.params.split_at(n_layers);
        Some(Self {
            pool: None,
            actor,
            actor_grads,
            actor_grad_layers,
            critics: [agent.critic.member(0), agent.critic.member(1)],
            targets: [agent.critic_target.member(0), agent.critic_target.member(1)],
            critic_grad_layers: [TwinCritic::member_of(gw, gb, 0), TwinCritic::member_of(gw, gb, 1)],
            critic_grads,
        })
    }

    /// The thread pool, sized from torch's intra-op setting n on the calling thread at the
    /// first update (a later change of the setting does not resize it): min(n, 2) threads,
    /// each running torch ops on n / 2 threads of its own (so one each on 2 cores; more cores
    /// than that were not measured).
    fn pool(&mut self) -> Option<Arc<rayon::ThreadPool>> {
        if self.pool.is_none() {
            let threads = tch::get_num_threads().max(1);
            let workers = threads.min(MAX_WORKERS);
            self.pool = build_pool(workers as usize, (threads / workers).max(1)).ok().map(Arc::new);
        }
        self.pool.clone()
    }
}

/// `workers` threads, each running torch ops on `torch_threads` intra-op threads.
fn build_pool(workers: usize, torch_threads: i32) -> Result<rayon::ThreadPool, rayon::ThreadPoolBuildError> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(workers)
        .thread_name(|i| format!("sac-update-{i}"))
        .start_handler(move |_| set_torch_threads_of_this_thread(torch_threads))
        .build()
}

/// Sets the number of intra-op threads torch ops use on this thread, leaving other threads
/// alone.
///
/// `at::set_num_threads` would also change the process-wide count that threads started later
/// take on their first torch op; so after that first initialisation (which `get_num_threads`
/// triggers), only this thread's OpenMP and MKL counts are set. Both functions are looked up in
/// the loaded libtorch: libgomp's `void omp_set_num_threads(int)`, and
/// `int MKL_Set_Num_Threads_Local(int)`, the by-value C entry that mkl_service.h maps
/// `mkl_set_num_threads_local` to (the lowercase symbol is the Fortran one, which takes a
/// pointer). A libtorch without OpenMP has neither; it falls back to `at::set_num_threads`,
/// which also sets the process-wide default.
fn set_torch_threads_of_this_thread(n: i32) {
    let _ = tch::get_num_threads();
    let lookup = |name: &std::ffi::CStr| {
        // SAFETY: dlsym with RTLD_DEFAULT only reads the loaded objects' symbol tables.
        let f = unsafe { libc::dlsym(libc::RTLD_DEFAULT, name.as_ptr()) };
        (!f.is_null()).then_some(f)
    };
    let (omp, mkl) = (lookup(c"omp_set_num_threads"), lookup(c"MKL_Set_Num_Threads_Local"));
    if let Some(f) = omp {
        // SAFETY: libgomp's `void omp_set_num_threads(int)`.
        unsafe { std::mem::transmute::<*mut libc::c_void, extern "C" fn(libc::c_int)>(f)(n) };
    }
    if let Some(f) = mkl {
        // SAFETY: MKL's `int MKL_Set_Num_Threads_Local(int)` (returns the previous count).
        let _ = unsafe {
            std::mem::transmute::<*mut libc::c_void, extern "C" fn(libc::c_int) -> libc::c_int>(f)(n)
        };
    }
    if omp.is_none() {
        tch::set_num_threads(n);
    }
}

/// `rayon::join` with autograd off on both threads (grad mode is thread-local).
fn join<RA: Send, RB: Send>(a: impl FnOnce() -> RA + Send, b: impl FnOnce() -> RB + Send) -> (RA, RB) {
    rayon::join(|| tch::no_grad(a), || tch::no_grad(b))
}

/// Runs Adam slices on both threads.
fn run_in_parallel(mut parts: Vec<AdamSlice>) {
    let second = parts.pop();
    let first = parts.pop();
    join(move || first.map(AdamSlice::run), move || second.map(AdamSlice::run));
}

/// a ~ π(s) with log π, and what the actor's backward needs.
struct ActorSample {
    trace: Trace,
    head: Tensor,
    dist: SquashedGaussian,
    noise: Tensor,
    action: Tensor,
    log_prob: Tensor,
}

impl ActorSample {
    fn draw(actor: &DenseStack, obs: &Tensor, noise: Tensor, act_dim: i64) -> Self {
        let (head, trace) = actor.forward_traced(obs);
        let (dist, action, log_prob) = squash(&head, &noise, act_dim);
        Self { trace, head, dist, noise, action, log_prob }
    }
}

/// The distribution of the actor head's output, and the action and log π drawn with `noise`.
fn squash(head: &Tensor, noise: &Tensor, act_dim: i64) -> (SquashedGaussian, Tensor, Tensor) {
    let dist = SacActor::dist_of_head(head, act_dim);
    let (action, log_prob) = dist.squash_with_log_prob(noise);
    (dist, action, log_prob)
}

/// Critic i's forward and backward on (s, a) against y: writes ∂L_Q/∂θ_i, returns its loss.
fn critic_step(critic: &DenseStack, grads: &DenseStack, x: &Tensor, y: &Tensor) -> f64 {
    let (q, trace) = critic.forward_traced(x);
    let (loss, g) = critic_member_loss_and_grad(&q, y);
    critic.backward(&trace, &g, Some(&grads.layers), false, false);
    loss
}

/// w_i ∂Q_i/∂a for the rows where w_i > 0 (the critic frozen), scattered into [B, A]: a
/// backward pass over only the rows where this critic is the minimum. `x` = [s, a] with
/// `act_dim` action columns last, `trace` its forward pass.
fn weighted_action_grad(critic: &DenseStack, trace: &Trace, w: &Tensor, x: &Tensor, act_dim: i64) -> Tensor {
    let rows = w.squeeze_dim(1).nonzero().squeeze_dim(1);
    let mut out = Tensor::zeros([x.size()[0], act_dim], (Kind::Float, x.device()));
    if rows.size()[0] > 0 {
        let g = w.index_select(0, &rows);
        let dx =
            critic.backward(&trace.rows(&rows), &g, None, true, false).expect("input gradient requested");
        let _ = out.index_copy_(0, &rows, &dx.narrow(1, x.size()[1] - act_dim, act_dim));
    }
    out
}

impl SacAgent {
    /// One gradient step through [`ParallelUpdate`]; `None` when this agent has none (or its
    /// thread pool could not start), and the caller runs the autograd update.
    pub(super) fn update_parallel(&mut self, batch: &Batch) -> Option<UpdateStats> {
        let pool = self.parallel.as_mut()?.pool()?;
        let batch = batch.handles();
        Some(pool.install(move || tch::no_grad(|| self.parallel_step(&batch))))
    }

    /// The update on a pool thread (see the module doc for the phases).
    fn parallel_step(&mut self, batch: &Batch) -> UpdateStats {
        let p = self.parallel.as_ref().expect("update_parallel checked");
        // The views are of the networks' own storage: loading copies in place, and only
        // `SacAgent::new` re-points parameters (before these views were taken).
        debug_assert!(
            p.actor.layers[0].w.data_ptr() == self.actor.latent_pi.layers[0].weight.data_ptr()
                && p.critics[0].layers[0].w.data_ptr() == self.critic.weights[0].data_ptr()
                && p.targets[0].layers[0].w.data_ptr() == self.critic_target.weights[0].data_ptr(),
            "stale parameter views"
        );
        let (b, act_dim) = (batch.obs.size()[0], self.act_dim);
        let opts = (Kind::Float, self.device);
        // ξ for a ~ π(s), then for a' ~ π(s'): the autograd update draws them in this order.
        let noise_pi = Tensor::randn([b, act_dim], opts);
        let noise_next = Tensor::randn([b, act_dim], opts);

        // 1. a ~ π(s) (kept for the actor step) | a' ~ π(s').
        let (actor, obs) = (p.actor.handles(), batch.obs.shallow_clone());
        let (actor2, next_obs) = (p.actor.handles(), batch.next_obs.shallow_clone());
        let (pi, (_, next_action, next_log_prob)) = join(
            move || ActorSample::draw(&actor, &obs, noise_pi, act_dim),
            // a' needs no backward: no trace kept.
            move || squash(&actor2.forward(&next_obs), &noise_next, act_dim),
        );

        // Entropy coefficient: α read before its update (as SB3).
        let ent_coef = self.entropy.value();
        let mean_log_prob = pi.log_prob.mean(Kind::Float).double_value(&[]);
        let ent_coef_loss = self.entropy.update(mean_log_prob);

        // 2. y = r + γ(1 − d)(min_i Q̄_i(s', a') − α log π(a'|s')) (eq. 4).
        let x_next = Tensor::cat(&[&batch.next_obs, &next_action], 1);
        let (t0, t1, xa, xb) =
            (p.targets[0].handles(), p.targets[1].handles(), x_next.shallow_clone(), x_next);
        let (q0, q1) = join(move || t0.forward(&xa), move || t1.forward(&xb));
        let y = soft_target(
            &batch.rewards,
            &batch.dones,
            self.hp.gamma,
            &q0.minimum(&q1),
            &next_log_prob,
            ent_coef,
        );

        // 3. L_Q = Σ_i ½ mean (Q_i(s, a) − y)² (eq. 5): both critics' gradients, then Adam.
        let x = Tensor::cat(&[&batch.obs, &batch.actions], 1);
        let [(c0, g0), (c1, g1)] =
            [0, 1].map(|i| (p.critics[i].handles(), p.critic_grad_layers[i].handles()));
        let (xa, ya, xb, yb) = (x.shallow_clone(), y.shallow_clone(), x, y);
        let (l0, l1) = join(move || critic_step(&c0, &g0, &xa, &ya), move || critic_step(&c1, &g1, &xb, &yb));
        run_in_parallel(self.critic_opt.step_in_parts(&p.critic_grads.flat, 2));

        // 4. L_π = mean(α log π(a|s) − min_i Q_i(s, a)) through the updated critics (eq. 6).
        let x_pi = Tensor::cat(&[&batch.obs, &pi.action], 1);
        let (c0, c1, xa, xb) =
            (p.critics[0].handles(), p.critics[1].handles(), x_pi.shallow_clone(), x_pi.shallow_clone());
        let ((q0, trace0), (q1, trace1)) =
            join(move || c0.forward_traced(&xa), move || c1.forward_traced(&xb));
        let min_q = q0.minimum(&q1);
        let actor_loss = (pi.log_prob.unsqueeze(-1) * ent_coef - &min_q).mean(Kind::Float).double_value(&[]);
        // ∂L_π/∂a = −(1/B) Σ_i w_i ∂Q_i/∂a, where w_i marks the critic that is the minimum (ties
        // share it evenly, as torch's amin backward): each critic's backward runs over its own
        // rows only. ∂L_π/∂log π = α/B.
        let (m0, m1) = (q0.eq_tensor(&min_q).to_kind(Kind::Float), q1.eq_tensor(&min_q).to_kind(Kind::Float));
        let share = (&m0 + &m1).reciprocal() * (-1.0 / b as f64);
        let (w0, w1) = (m0 * &share, m1 * share);
        let (c0, c1, xa, xb) = (p.critics[0].handles(), p.critics[1].handles(), x_pi.shallow_clone(), x_pi);
        let (g0, g1) = join(
            move || weighted_action_grad(&c0, &trace0, &w0, &xa, act_dim),
            move || weighted_action_grad(&c1, &trace1, &w1, &xb, act_dim),
        );
        let g_action = g0 + g1;
        let g_log_prob = Tensor::full([b], ent_coef / b as f64, opts);
        let (g_mean, g_log_std) = pi.dist.squash_backward(&pi.noise, &pi.action, &g_action, &g_log_prob);
        let g_head = SacActor::dist_of_head_backward(&pi.head, act_dim, &g_mean, &g_log_std);

        // 5. The actor's gradients | the Polyak update of the targets (SB3 does it after the
        // actor step; the actor step does not touch the critics, so the order is free).
        self.n_updates += 1;
        let polyak = self.n_updates.is_multiple_of(self.hp.target_update_interval as u64);
        let (actor, grads, trace) = (p.actor.handles(), p.actor_grad_layers.handles(), pi.trace);
        let (target, online, tau) =
            (self.target_flat.handles(), self.critic_opt.group.handles(), self.hp.tau);
        join(
            move || actor.backward(&trace, &g_head, Some(&grads.layers), false, true),
            move || polyak.then(|| target.polyak_update_from(&online, tau)),
        );
        run_in_parallel(self.actor_opt.step_in_parts(&p.actor_grads.flat, 2));

        UpdateStats {
            critic_loss: l0 + l1,
            actor_loss,
            actor_updated: true,
            ent_coef,
            ent_coef_loss,
            entropy: -mean_log_prob,
            ..Default::default()
        }
    }
}
