//! Keeps large buffers (lidar clouds and frames of hundreds of kilobytes, one every 50 ms)
//! in the heap, so each new one does not cost a fresh mapping and its page faults.

/// glibc gives every allocation above a threshold (128 KiB to start) its own mapping and
/// unmaps it when freed: a 20,000-point cloud then costs some 150 us of page faults on each
/// arrival. Raising the thresholds keeps such buffers for reuse. A no-op elsewhere.
pub fn keep_large_buffers() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator tunables; it is called before the agent's
    // threads allocate anything large, and any value is valid for these two parameters.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 64 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 256 << 20);
    }
}
