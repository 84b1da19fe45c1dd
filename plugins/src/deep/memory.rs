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
//! its size under this policy against 3.0× without. So the policy is set only once a
//! network is built ([`PointNet::new`](super::pointnet::PointNet::new),
//! [`VoxNet::new`](super::voxnet::VoxNet::new)), not for every graph.
//!
//! It only reaches glibc's main arena: the arenas of other threads are heaps of at most
//! 64 MiB, so they `mmap` a 128 MiB block whatever the threshold, and `flow run` trains on
//! a rayon worker. [`share_one_arena`], called by the command line at start-up, puts every
//! thread on the main arena: PointNet's training in `flow compare` went from 42.5 to
//! 23.2 s for 3 epochs on the primitive shapes, and `flow run graphs/binpick.yaml
//! --threads 2` took the same time with it as without (0.89–0.91 s against 0.89 s).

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

/// Puts every thread of the process on glibc's main arena (`M_ARENA_MAX` = 1), so that
/// [`keep_freed_memory`] reaches all of them; a no-op on other C libraries. Call at
/// start-up, before other threads allocate (a thread keeps the arena it started with).
pub fn share_one_arena() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: sets one allocator parameter, at start-up (documented in `man 3 mallopt`).
    unsafe {
        libc::mallopt(libc::M_ARENA_MAX, 1);
    }
}
