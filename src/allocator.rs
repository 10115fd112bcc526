//! glibc malloc settings for a process that allocates and frees tens of MiB
//! of tensors per forward.
//!
//! By default glibc serves blocks above an adaptive threshold (128 KiB to
//! 32 MiB) with `mmap`, unmaps them on free, and returns the heap's free top
//! to the kernel beyond 128 KiB. Every forward then faults its buffers in
//! again and the kernel zeroes each fresh page: `clear_page` took 13.5% of a
//! 1-thread profile of the trained cpu model. Keeping freed memory in the
//! process costs nothing but resident size, which stays at the peak of one
//! forward per thread (the server's RSS bar is unaffected).

/// Largest block glibc accepts as the mmap threshold on 64-bit (HEAP_MAX / 2);
/// bigger blocks still get their own mapping.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
const MMAP_THRESHOLD: libc::c_int = 32 << 20;

/// Keeps freed heap memory for reuse instead of handing it back to the
/// kernel. Call once at start-up; safe to call again.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator parameters; it takes glibc's
    // arena lock and is sound at any time.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD);
        libc::mallopt(libc::M_TRIM_THRESHOLD, libc::c_int::MAX);
    }
}
