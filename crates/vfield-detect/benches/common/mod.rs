//! The allocator set-up every vfield-detect bench shares with the `vfield` binary: mimalloc as the global
//! allocator (see the workspace manifest: big tensors are reused, not page-faulted afresh) and freed memory kept.

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// As `vfield` does at startup (`keep_freed_memory` in crates/vfield-cli/src/main.rs): mimalloc never purges freed
/// memory (option 15, `mi_option_purge_delay`, set to -1) unless `MIMALLOC_PURGE_DELAY` is set.
#[allow(unsafe_code)]
pub fn keep_freed_memory() {
    if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none() {
        // SAFETY: stores an option value; runs before the benchmark creates a device or any thread.
        unsafe { libmimalloc_sys::mi_option_set(15, -1) }
    }
}
