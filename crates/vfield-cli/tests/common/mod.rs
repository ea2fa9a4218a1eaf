//! What the end-to-end tests of the `vfield` binary share: running it, and the tiny detector profile set up for a
//! few simulated frames.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// Runs `vfield ARGS`, asserts that it succeeded, and returns its stdout and stderr together.
pub fn vfield(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_vfield")).args(args).output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "vfield {args:?} failed:\n{text}");
    text
}

/// `vfield ARGS` that must fail cleanly (an error, not a panic or an abort); returns its stderr.
pub fn fails(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_vfield")).args(args).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "vfield {args:?} succeeded:\n{}", String::from_utf8_lossy(&out.stdout));
    assert!(out.status.code().is_some(), "vfield {args:?} was killed by a signal:\n{stderr}");
    assert!(!stderr.contains("panicked"), "vfield {args:?} panicked:\n{stderr}");
    stderr
}

/// The tiny profile with `epochs` epochs and the simulator's train / val splits, written to `dir/tiny.toml`.
pub fn tiny_config(dir: &Path, epochs: usize) -> PathBuf {
    let cfg = dir.join("tiny.toml");
    let text = std::fs::read_to_string(
        crashd_io::sample_data::manifest_dir(env!("CARGO_MANIFEST_DIR"))
            .join("../vfield-detect/configs/pointpillars_tiny.toml"),
    )
    .unwrap()
    .replace("epochs = 30", &format!("epochs = {epochs}"));
    std::fs::write(&cfg, text).unwrap();
    cfg
}
