//! `vfield predict`: runs a trained run directory's detector over a dataset directory (KITTI, CrashD or Waymo
//! KITTI-format) and writes one KITTI result file (with score) per frame.

use std::path::PathBuf;

use anyhow::{Context, Result};
use vfield_detect::run::predict::predict_source_in;

/// Arguments of `vfield predict`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Run directory written by `vfield train`.
    #[arg(long)]
    pub run: PathBuf,
    /// Dataset directory (KITTI, CrashD or Waymo KITTI-format).
    #[arg(long)]
    pub data: PathBuf,
    /// Output directory for `<id>.txt` prediction files (for a CrashD root of several class folders:
    /// `<class folder>/<id>.txt`, its frame ids repeating across class folders).
    #[arg(long)]
    pub out: PathBuf,
    /// `ImageSets/<split>.txt` to predict (default: every frame).
    #[arg(long, default_value = "")]
    pub split: String,
    /// Backend: `flex` (CPU, default) or `wgpu`.
    #[arg(long, default_value = "flex")]
    pub device: String,
    /// Waymo data in KITTI format for a KITTI-trained detector: read it through the paper's transfer transform
    /// (points and boxes cropped to x in [0, 70] m, |y| <= 40 m, and lowered 1.6 m to KITTI's sensor height). The
    /// boxes are written in the dataset's own camera frame, to be evaluated against its labels with
    /// `vfield eval --transfer --iou Car=0.5`.
    #[arg(long)]
    pub transfer: bool,
}

pub fn run(a: &Args) -> Result<()> {
    let device = super::train::device(&a.device)?;
    let opts = crashd_io::layout::OpenOptions {
        split: (!a.split.is_empty()).then(|| a.split.clone()),
        transfer: a.transfer.then(crashd_io::waymo::TransferTransform::default),
        ..crashd_io::layout::OpenOptions::default()
    };
    let opened = crashd_io::layout::open_with(&a.data, &opts)
        .with_context(|| format!("opening {} (split `{}`)", a.data.display(), a.split))?;
    for p in &opened.problems {
        eprintln!("warning: {p}");
    }
    for w in &opened.warnings {
        eprintln!("warning: {}: {}", w.frame, w.warning);
    }
    let name = a.data.display().to_string();
    // A CrashD root's frame ids repeat across its class folders: one folder of results per class folder (one
    // class folder alone writes into --out itself).
    let subdirs = opened.folder_of.as_deref().filter(|f| f.iter().any(|x| *x != f[0]));
    let r = predict_source_in(&a.run, &*opened.source, &name, &a.out, &device, subdirs)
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
