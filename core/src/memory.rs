//! Memory: what the machine can give a run, and how the engine's large arrays get it.
//!
//! A rank of a split run allocates its per-slot arrays for the whole lattice and writes
//! its part of them only (docs/distributed.md, "Memory per rank"): pages it never
//! writes are never given memory, because a large allocation is a fresh `mmap` of zero
//! pages. glibc's allocator breaks that by default. When a large block is freed it
//! raises its `mmap` threshold to that block's size (up to 32 MiB), so the next
//! allocation of a lattice-sized array comes from the heap instead, and `calloc` zeroes
//! it by writing every page: a temporary per-slot array freed once (the damage of a
//! history row) made every later one whole-lattice resident, about 10 MiB a rank on
//! the 393,216-node bar. Fixing the threshold keeps every large array a fresh mapping.

use std::sync::Once;

/// Blocks of this many bytes or more are always mapped fresh (and unmapped on free):
/// glibc's default starting threshold, kept fixed.
pub const MMAP_THRESHOLD_BYTES: usize = 128 * 1024;

/// Fixes the allocator's `mmap` threshold at [`MMAP_THRESHOLD_BYTES`], once per
/// process. A no-op where the C library is not glibc. It changes where memory comes
/// from, never a result.
pub fn keep_large_arrays_lazy() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        #[cfg(all(target_os = "linux", target_env = "gnu"))]
        // SAFETY: mallopt takes no pointers and only sets an allocator parameter, under
        // glibc's own arena locks, so it is sound at any time and on any thread.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES as libc::c_int);
        }
    });
}

/// Memory the machine can give this run now (bytes), from /proc/meminfo's MemAvailable;
/// `None` where it cannot be read.
pub fn available_memory() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/meminfo").ok()?;
    let kb: f64 = s
        .lines()
        .find(|l| l.starts_with("MemAvailable:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()?;
    Some(kb * 1024.0)
}
