//! Process-wide settings that make libtorch's CPU path faster.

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
