//! The memory policy of a process that trains or runs a deep classifier: keep freed memory
//! for reuse instead of returning it to the system.
//!
//! The networks allocate and free activations of 32 768 × 1 024 floats (128 MiB) many
//! times per training step. glibc serves blocks above its mmap threshold (at most 32 MiB by
//! its dynamic rule) with fresh `mmap`s and unmaps them on `free`, so every step paid ~32 k
//! page faults per activation and the kernel's zeroing: a third of the PointNet step in
//! `perf`. Served from the heap and never trimmed, the pages stay mapped between steps.
//! Measured with `RAYON_NUM_THREADS=2 flow bench pointnet` (2 cores, Zen 5): Adam step
//! 1.89 s → 1.21 s, inference 12.7 → 4.2 ms per cloud (and no longer bimodal). jemalloc
//! (`LD_PRELOAD`, decay off) measured slower than both (2.69 s), so the system allocator
//! stays, tuned.
//!
//! The cost is that the resident size stays at its peak until the process ends, and that
//! the heap fragments more: a million-point frame through `graphs/binpick.yaml` cost 3.5×
//! its size under this policy against 2.8× without. So the policy is set only once a
//! network is built ([`PointNet::new`](super::pointnet::PointNet::new),
//! [`VoxNet::new`](super::voxnet::VoxNet::new)), not for every graph.

use std::sync::Once;

/// Tells glibc's allocator, once per process, to serve every block from its heap and never
/// to trim the heap (`mallopt`); a no-op on other C libraries.
pub fn keep_freed_memory() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        #[cfg(all(target_os = "linux", target_env = "gnu"))]
        // SAFETY: `mallopt` only sets allocator parameters (glibc takes the main arena's
        // lock for it), once. Both values are documented (`man 3 mallopt`): the largest
        // threshold an `int` holds, and −1 to turn trimming off.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, i32::MAX);
            libc::mallopt(libc::M_TRIM_THRESHOLD, -1);
        }
    });
}
