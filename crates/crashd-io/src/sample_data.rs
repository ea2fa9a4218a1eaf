//! Where the project's real sample frames live, for tests and examples: `$VFIELD_SAMPLE_DATA`, else
//! `../shared/data` beside the repository.

use std::path::{Path, PathBuf};

/// The sample-data directory (the one holding `kitti-sample/`), seen from a crate's manifest directory
/// (`env!("CARGO_MANIFEST_DIR")` of a crate under `crates/`). `None`, with the reason printed to stderr, when it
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
