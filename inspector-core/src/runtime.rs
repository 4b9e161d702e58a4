//! Process-wide and per-thread settings that make libtorch's CPU path faster.

/// Keeps freed tensor buffers in the heap instead of returning them to the OS.
///
/// glibc serves allocations above its mmap threshold (128 KiB at start) with fresh `mmap`s
/// and trims freed memory back to the OS; a training step allocates and frees many tensors of
/// 0.25–2 MiB, so every step paid page faults to zero new pages. Raising both thresholds makes
/// the allocator reuse that memory (the profile and the time saved: docs/training-speed.md,
/// "Allocator thresholds").
/// Call once at start-up, before the first tensor.
pub fn tune_allocator() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    unsafe {
        // SAFETY: mallopt only changes allocator parameters; called before other threads exist.
        libc::mallopt(libc::M_MMAP_THRESHOLD, 64 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 256 << 20);
    }
}

/// The CPU model as the OS names it (`model name` of /proc/cpuinfo) and the cores this process
/// may use, e.g. `Intel(R) Xeon(R) Processor, 2 cores`: what every speed figure must name.
pub fn cpu_model() -> String {
    let name = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| format!("unknown {} CPU", std::env::consts::ARCH));
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    format!("{name}, {cores} cores")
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
pub fn set_torch_threads_of_this_thread(n: i32) {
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

/// This thread runs torch ops on one intra-op thread until the guard drops (then on the
/// process-wide count again).
///
/// For the training loop's thread while the update runs on a thread pool of its own: the
/// loop's ops (an action for one observation, a few per step) are tiny, but MKL still splits
/// its GEMV over an OpenMP team, whose idle worker then spins on a core for milliseconds and
/// takes it from the update's threads (docs/training-speed.md, "One thread for the loop").
pub struct OneTorchThread(i32);

impl OneTorchThread {
    pub fn new() -> Self {
        let before = tch::get_num_threads();
        set_torch_threads_of_this_thread(1);
        Self(before)
    }
}

impl Default for OneTorchThread {
    fn default() -> Self {
        Self::new()
    }
}

impl Drop for OneTorchThread {
    fn drop(&mut self) {
        set_torch_threads_of_this_thread(self.0);
    }
}
