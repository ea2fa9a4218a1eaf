//! `vfield predict`: runs a trained run directory's detector over a dataset directory (KITTI, CrashD or Waymo
//! KITTI-format) and writes one KITTI result file (with score) per frame.

use std::path::PathBuf;

use anyhow::{Context, Result};
use vfield_detect::run::predict::predict_source;

/// Arguments of `vfield predict`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Run directory written by `vfield train`.
    #[arg(long)]
    pub run: PathBuf,
    /// Dataset directory (KITTI, CrashD or Waymo KITTI-format).
    #[arg(long)]
    pub data: PathBuf,
    /// Output directory for `<id>.txt` prediction files.
    #[arg(long)]
    pub out: PathBuf,
    /// `ImageSets/<split>.txt` to predict (default: every frame).
    #[arg(long, default_value = "")]
    pub split: String,
    /// Backend: `flex` (CPU, default) or `wgpu`.
    #[arg(long, default_value = "flex")]
    pub device: String,
}

pub fn run(a: &Args) -> Result<()> {
    let device = super::train::device(&a.device)?;
    let split = (!a.split.is_empty()).then_some(a.split.as_str());
    let opened = crashd_io::layout::open_split(&a.data, split)
        .with_context(|| format!("opening {} (split `{}`)", a.data.display(), a.split))?;
    for p in &opened.problems {
        eprintln!("warning: {p}");
    }
    for w in &opened.warnings {
        eprintln!("warning: {}: {}", w.frame, w.warning);
    }
    let name = a.data.display().to_string();
    let r = predict_source(&a.run, &*opened.source, &name, &a.out, &device)
        .with_context(|| format!("predicting {} with {}", a.data.display(), a.run.display()))?;
    super::train::print_warnings(&r.warnings);
    println!(
        "{} frames, {} detections, {:.1} ms per frame in the detector; predictions in {}",
        r.frames,
        r.detections,
        1e3 * r.detector_seconds / r.frames.max(1) as f64,
        a.out.display()
    );
    Ok(())
}
