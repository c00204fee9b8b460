//! Keep freed heap memory in the process.
//!
//! Every camera frame allocates and frees images and grasp maps of a few hundred kilobytes
//! (OpenCV's pre-processing Mats, the 300 × 300 maps). With glibc's defaults such blocks come
//! from fresh `mmap`s, or from a heap top that `free` trims back to the kernel, so each frame
//! faults its buffers in again: GG-CNN post-processing in `benches/grasp.rs` took 1.3 million
//! page faults in 3.5 s and 1.49 ms per call in wall time, against 0.72 ms with this set-up
//! (its CPU time, 0.79 ms, is the same either way). Real-time programs set the allocator up
//! the same way; the cost is that the process keeps its high-water mark of heap.

/// Blocks below this come from the heap, not from their own `mmap` (glibc's upper limit).
const MMAP_THRESHOLD_BYTES: i32 = 32 << 20;
/// Free memory at the heap top kept rather than returned to the kernel.
const TRIM_THRESHOLD_BYTES: i32 = 256 << 20;

/// Tell glibc's allocator to reuse freed blocks instead of returning them to the kernel. Call
/// once at start-up; elsewhere (not glibc) it does nothing.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallopt only sets allocator parameters; it takes the allocator's own lock.
        let ok = unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES) == 1
        };
        if !ok {
            tracing::warn!("mallopt refused the allocator settings; frames may page-fault");
        }
    }
}

#[cfg(all(test, target_os = "linux", target_env = "gnu"))]
mod tests {
    use super::*;

    /// Minor page faults of the calling thread so far.
    fn thread_minor_faults() -> i64 {
        // SAFETY: getrusage writes into the zeroed struct we pass.
        let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
        assert_eq!(
            unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut usage) },
            0
        );
        usage.ru_minflt
    }

    #[test]
    fn a_freed_frame_buffer_is_reused_without_faulting_it_in_again() {
        keep_freed_memory();
        // A frame's worth of buffers alive together, then all freed (as the maps of one
        // frame are): 8 MiB at the heap top, more than glibc's default trim point.
        const BYTES: usize = 1 << 20;
        let cycle = || {
            let bufs: Vec<Vec<u8>> = (0..8).map(|_| vec![1u8; BYTES]).collect();
            drop(std::hint::black_box(bufs));
        };
        for _ in 0..5 {
            cycle();
        }
        let before = thread_minor_faults();
        for _ in 0..20 {
            cycle();
        }
        let faults = thread_minor_faults() - before;
        // Returned to the kernel each time, every cycle would fault in all 2048 pages again.
        assert!(faults < 200, "{faults} page faults in 20 cycles of 8 MiB");
    }
}
