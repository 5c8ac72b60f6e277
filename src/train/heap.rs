//! Keeps a training step's freed buffers in the process heap. With glibc's defaults, a freed
//! block of several megabytes goes back to the system (unmapped, or trimmed off the top of the
//! heap), so the next step's activations and gradients, allocated with the same sizes, fault
//! every page in and have it zeroed by the kernel again: 12 % of an FCAE step's CPU time.

use std::sync::Once;

/// Largest allocation still served from the heap (glibc's ceiling for `M_MMAP_THRESHOLD` on
/// 64-bit systems); larger ones are mapped on their own.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
const MMAP_THRESHOLD: i32 = 32 << 20;
/// Free memory at the top of the heap kept before it is returned to the system.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
const TRIM_THRESHOLD: i32 = 1 << 30;

/// Tells the allocator (glibc's; elsewhere nothing happens) to keep freed blocks for reuse
/// instead of returning them to the system. Process-wide and idempotent; the training loop
/// calls it once.
pub(crate) fn keep_freed_buffers() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        #[cfg(all(target_os = "linux", target_env = "gnu"))]
        // SAFETY: `mallopt` only changes allocator parameters; both values are in range.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD);
            libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD);
        }
    });
}
