//! Inference over any [`FrameSource`] with a trained run: one KITTI result file (16 columns, with score) per frame,
//! written through crashd-io's atomic label writer.

use std::path::{Path, PathBuf};

use burn::prelude::*;
use crashd_io::FrameSource;

use crate::data::{DataError, LabelledFrame, LoadOptions, load};
use crate::detector::DetectError;
use crate::post::nms::Detection;
use crate::run::evaluate::{EvaluateError, detection_object, predict_frames};
use crate::run::train::{TrainError, load_run};

/// Errors of [`predict_source`] and [`write_predictions`].
#[derive(Debug, thiserror::Error)]
pub enum PredictError {
    /// The run directory (its config or weights).
    #[error(transparent)]
    Run(#[from] TrainError),
    /// The frames.
    #[error(transparent)]
    Data(#[from] DataError),
    /// The detector.
    #[error(transparent)]
    Detect(#[from] DetectError),
    /// A detection that cannot be written as a KITTI label.
    #[error(transparent)]
    Label(#[from] EvaluateError),
    /// A result file or folder could not be written.
    #[error(transparent)]
    Write(#[from] crashd_io::IoError),
}

/// What [`predict_source`] did.
#[derive(Debug, Clone)]
pub struct PredictReport {
    /// Frames predicted.
    pub frames: usize,
    /// Detections written.
    pub detections: usize,
    /// Seconds spent in the detector (voxelisation, network, decoding, NMS), excluding IO.
    pub detector_seconds: f64,
    /// The loaders' non-fatal findings.
    pub warnings: Vec<String>,
    /// The frames and their detections (for evaluation by the caller).
    pub results: Vec<(LabelledFrame, Vec<Detection>)>,
}

/// Writes `out_dir/<id>.txt` for every frame.
///
/// # Errors
/// [`PredictError::Write`] naming the file that could not be written, [`PredictError::Label`] for a detection of
/// a class the detector does not have.
pub fn write_predictions(
    out_dir: &Path,
    frames: &[LabelledFrame],
    dets: &[Vec<Detection>],
    class_names: &[String],
) -> Result<(), PredictError> {
    write_predictions_in(out_dir, frames, dets, class_names, None)
}

/// [`write_predictions`], frame `i` into `out_dir/subdirs[i]/<id>.txt` when `subdirs` is given (a CrashD root,
/// whose frame ids repeat across its class folders: one folder of results per class folder).
///
/// # Errors
/// As [`write_predictions`].
pub fn write_predictions_in(
    out_dir: &Path,
    frames: &[LabelledFrame],
    dets: &[Vec<Detection>],
    class_names: &[String],
    subdirs: Option<&[String]>,
) -> Result<(), PredictError> {
    for (i, (f, d)) in frames.iter().zip(dets).enumerate() {
        let dir = match subdirs.and_then(|s| s.get(i)) {
            Some(sub) => out_dir.join(sub),
            None => out_dir.to_path_buf(),
        };
        std::fs::create_dir_all(&dir).map_err(|source| crashd_io::IoError::Os { path: dir.clone(), source })?;
        let objects: Result<Vec<_>, EvaluateError> = d.iter().map(|x| detection_object(x, class_names, f)).collect();
        let path: PathBuf = dir.join(format!("{}.txt", f.sample.id));
        crashd_io::write_label_file(&path, &objects?)?;
    }
    if frames.is_empty() {
        std::fs::create_dir_all(out_dir)
            .map_err(|source| crashd_io::IoError::Os { path: out_dir.to_path_buf(), source })?;
    }
    Ok(())
}

/// Loads the run, predicts every frame of `source` (named `source_name` in messages) and writes the KITTI result
/// files to `out_dir`. The run's `data.fov_filter` applies to the frames as it did in training.
///
/// # Errors
/// [`PredictError`] for the run, the data or the output.
pub fn predict_source(
    run_dir: &Path,
    source: &dyn FrameSource,
    source_name: &str,
    out_dir: &Path,
    device: &Device,
) -> Result<PredictReport, PredictError> {
    predict_source_in(run_dir, source, source_name, out_dir, device, None)
}

/// [`predict_source`], frame `i` of the source written into `out_dir/subdirs[i]/` when `subdirs` is given
/// ([`write_predictions_in`]).
///
/// # Errors
/// As [`predict_source`].
pub fn predict_source_in(
    run_dir: &Path,
    source: &dyn FrameSource,
    source_name: &str,
    out_dir: &Path,
    device: &Device,
    subdirs: Option<&[String]>,
) -> Result<PredictReport, PredictError> {
    let (cfg, model) = load_run(run_dir, device)?;
    let class_names = cfg.model.class_names();
    let opts = LoadOptions { class_names: &class_names, fov_filter: cfg.data.fov_filter, limit: 0 };
    let loaded = load(source, source_name, &opts)?;
    let t = std::time::Instant::now();
    let dets = predict_frames(&model, &loaded.frames, cfg.train.batch_size)?;
    let seconds = t.elapsed().as_secs_f64();
    write_predictions_in(out_dir, &loaded.frames, &dets, &class_names, subdirs)?;
    let detections = dets.iter().map(Vec::len).sum();
    Ok(PredictReport {
        frames: loaded.frames.len(),
        detections,
        detector_seconds: seconds,
        warnings: loaded.warnings,
        results: loaded.frames.into_iter().zip(dets).collect(),
    })
}
