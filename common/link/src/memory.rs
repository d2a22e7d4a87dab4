//! The C allocator's settings for the agent and the broker: the memory one keyframe's work
//! frees is kept for the next keyframe instead of being handed back to the kernel.
//!
//! glibc's malloc gives memory back when the free space at the top of a heap passes its trim
//! threshold, and serves large blocks (above a threshold that starts at 128 KiB) from their
//! own mappings, unmapped when freed. The agent's buffers for a scan and the broker's for a
//! search or a map update are freed and allocated again for every keyframe, so each touched
//! its pages afresh: about 19,000 minor page faults a second over 16 agents at 2 keyframes a
//! second, each a kernel entry that zeroes a page and, on a virtual machine whose host takes
//! free guest memory back, an exit to the host (`docs/EVALUATION.md`, "Page faults").

/// Largest block served from a heap (glibc's limit for this setting); larger ones still get
/// their own mapping.
pub const MMAP_THRESHOLD: i32 = 32 << 20;
/// Free space at the top of a heap that is kept rather than given back.
pub const TRIM_THRESHOLD: i32 = 1 << 30;
/// Extra space a heap grows by when it must grow.
pub const TOP_PAD: i32 = 16 << 20;

/// Keep freed memory for reuse (glibc's `mallopt`: [`MMAP_THRESHOLD`], [`TRIM_THRESHOLD`],
/// [`TOP_PAD`]). Returns whether the allocator took every setting; elsewhere than on
/// glibc it does nothing and returns false. Call it early in `main`, before the work starts.
pub fn keep_freed_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        let settings = [
            (libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD),
            (libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD),
            (libc::M_TOP_PAD, TOP_PAD),
        ];
        // Every setting is tried, even after one is refused.
        let taken = settings.map(|(param, value)| {
            // SAFETY: mallopt only sets a parameter of the allocator, under the allocator's
            // own lock; it reads and writes no memory of ours.
            #[allow(unsafe_code)]
            let taken = unsafe { libc::mallopt(param, value) };
            taken == 1
        });
        taken.iter().all(|t| *t)
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}
