//! Where the project's real sample frames live, for tests and examples: `$VFIELD_SAMPLE_DATA`, else
//! `../shared/data` beside the repository.

use std::path::{Path, PathBuf};

/// The manifest directory of the crate whose test, bench or example is running: the `CARGO_MANIFEST_DIR` that
/// cargo sets when it runs one, else `built` (pass `env!("CARGO_MANIFEST_DIR")`, the directory at build time).
///
/// Why not `env!` alone: cargo fingerprints a path package by its path relative to the workspace, so a clone
/// at another path that shares a target directory (`.ci/run`'s fixed cache) reuses the test binaries built in
/// the first clone, with the first clone's directory compiled in. Such a test then reads the other clone's
/// files, or fails on a folder that no longer exists (seen: a test binary of `/check/work/main` run from
/// `/work/main`).
#[must_use]
pub fn manifest_dir(built: &str) -> PathBuf {
    std::env::var_os("CARGO_MANIFEST_DIR").map_or_else(|| PathBuf::from(built), PathBuf::from)
}

/// The sample-data directory (the one holding `kitti-sample/`), seen from a crate's manifest directory
/// ([`manifest_dir`] of a crate under `crates/`). `None`, with the reason printed to stderr, when it
/// is absent, so that a test can skip itself visibly.
#[must_use]
pub fn locate(manifest_dir: &Path) -> Option<PathBuf> {
    let p = std::env::var_os("VFIELD_SAMPLE_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| manifest_dir.join("../../../shared/data"));
    if p.join("kitti-sample").is_dir() {
        Some(p)
    } else {
        eprintln!("skipped: sample data not found at {} (set VFIELD_SAMPLE_DATA)", p.display());
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_run_time_manifest_directory_wins_over_the_built_one() {
        // `cargo test` sets CARGO_MANIFEST_DIR for the test process: the directory of this crate as it is now.
        let dir = manifest_dir("/a/clone/that/moved/crates/crashd-io");
        assert!(dir.join("Cargo.toml").is_file(), "{}", dir.display());
        assert!(dir.join("src/sample_data.rs").is_file(), "{}", dir.display());
    }
}
