//! Inference over any [`FrameSource`] with a trained run: one KITTI result file (16 columns, with score) per frame,
//! written through crashd-io's atomic label writer. The source is streamed: [`PREDICT_CHUNK`] frames at a time are
//! read, predicted, written and dropped, so memory does not grow with the source.

use std::path::{Path, PathBuf};

use burn::prelude::*;
use crashd_io::FrameSource;

use crate::data::{DataError, LabelledFrame, LoadOptions, load_range};
use crate::detector::{DetectError, Detector};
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

/// Frames [`predict_source`] reads, predicts and writes at a time, rounded up to whole batches of the run's
/// `train.batch_size` (so the batches are those of one pass over all frames, and so are the bytes written). A
/// KITTI frame's points take about 1.7 MB: a chunk holds about 220 MB, whatever the source's size.
pub const PREDICT_CHUNK: usize = 128;

/// What [`predict_source`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct PredictReport {
    /// Frames predicted.
    pub frames: usize,
    /// Detections written.
    pub detections: usize,
    /// Seconds spent in the detector (voxelisation, network, decoding, NMS), excluding IO.
    pub detector_seconds: f64,
    /// The loaders' non-fatal findings.
    pub warnings: Vec<String>,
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
/// files to `out_dir`. The run's `data.fov_filter` applies to the frames as it did in training. The frames are
/// streamed, [`PREDICT_CHUNK`] at a time.
///
/// # Errors
/// [`PredictError`] for the run, the data or the output. A frame that cannot be read stops the run there: the
/// result files of the chunks before it are written (each atomically), none of its own chunk.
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
    let opts = LoadOptions { class_names: &cfg.model.class_names(), fov_filter: cfg.data.fov_filter, limit: 0 };
    let chunk = PREDICT_CHUNK.div_ceil(cfg.train.batch_size.max(1)) * cfg.train.batch_size.max(1);
    let target = Target { out_dir, subdirs };
    predict_stream(&model, source, source_name, &opts, cfg.train.batch_size, chunk, &target)
}

/// Where [`predict_stream`] writes (as [`write_predictions_in`]).
struct Target<'a> {
    out_dir: &'a Path,
    subdirs: Option<&'a [String]>,
}

/// Frames `chunk` at a time: read (side by side), predicted in batches of `batch_size`, written, dropped.
fn predict_stream(
    model: &dyn Detector,
    source: &dyn FrameSource,
    source_name: &str,
    opts: &LoadOptions<'_>,
    batch_size: usize,
    chunk: usize,
    target: &Target<'_>,
) -> Result<PredictReport, PredictError> {
    let n = source.len();
    if n == 0 {
        return Err(DataError::Empty { source_name: source_name.to_string() }.into());
    }
    let mut report = PredictReport { frames: 0, detections: 0, detector_seconds: 0.0, warnings: Vec::new() };
    let mut start = 0;
    while start < n {
        let range = start..n.min(start.saturating_add(chunk.max(1)));
        let loaded = load_range(source, range.clone(), opts)?;
        let t = std::time::Instant::now();
        let dets = predict_frames(model, &loaded.frames, batch_size)?;
        report.detector_seconds += t.elapsed().as_secs_f64();
        // Frame i of the source goes to subdirs[i]: this chunk's frames are the range's.
        let subdirs = target.subdirs.map(|s| &s[range.start.min(s.len())..range.end.min(s.len())]);
        write_predictions_in(target.out_dir, &loaded.frames, &dets, opts.class_names, subdirs)?;
        report.frames += loaded.frames.len();
        report.detections += dets.iter().map(Vec::len).sum::<usize>();
        report.warnings.extend(loaded.warnings);
        start = range.end;
    }
    report.warnings.dedup();
    Ok(report)
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use crashd_io::{Frame, IoError};
    use vfield_geom::rng::SplitMix64;

    use super::*;
    use crate::data::load;
    use crate::{Config, Frozen, PointPillars};

    /// Frames of points drawn from their index; frame `i` is named `i % 4`, so ids repeat across the two result
    /// folders of [`subdirs`] as a CrashD root's do.
    struct Noise(usize);

    impl FrameSource for Noise {
        fn len(&self) -> usize {
            self.0
        }
        fn id(&self, i: usize) -> Option<String> {
            (i < self.0).then(|| format!("{:06}", i % 4))
        }
        fn load(&self, i: usize) -> Result<Frame, IoError> {
            let id =
                self.id(i).ok_or_else(|| IoError::Missing { path: "<noise>".into(), what: format!("frame {i}") })?;
            let mut rng = SplitMix64::new(i as u64);
            let points = (0..1500)
                .map(|_| {
                    let p = [
                        rng.uniform(0.0, 25.0),
                        rng.uniform(-12.0, 12.0),
                        rng.uniform(-1.8, 0.2),
                        rng.uniform(0.0, 1.0),
                    ];
                    p.map(|x| x as f32)
                })
                .collect();
            Ok(Frame { id, points, ..Frame::default() })
        }
    }

    /// Frames 0-3 into `a/`, the rest into `b/`.
    fn subdirs(n: usize) -> Vec<String> {
        (0..n).map(|i| if i < 4 { "a".to_string() } else { "b".to_string() }).collect()
    }

    /// Every file under `dir`, by its path below `dir`, with its bytes.
    fn files(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
        let mut out = BTreeMap::new();
        let mut todo = vec![dir.to_path_buf()];
        while let Some(d) = todo.pop() {
            for e in std::fs::read_dir(&d).unwrap() {
                let p = e.unwrap().path();
                if p.is_dir() {
                    todo.push(p);
                } else {
                    out.insert(p.strip_prefix(dir).unwrap().to_path_buf(), std::fs::read(&p).unwrap());
                }
            }
        }
        out
    }

    /// Streaming in chunks of whole batches writes the bytes of one pass over all frames held in memory (what
    /// prediction did before it streamed), each frame into its own result folder, and reports the same counts.
    #[test]
    fn chunks_of_whole_batches_write_the_bytes_of_one_pass() {
        let mut cfg = Config::builtin("tiny").unwrap();
        // An untrained head scores its prior (0.01): keep those detections, so that there are bytes to compare.
        cfg.post.score_threshold = 0.005;
        let device = Device::flex();
        let model = Frozen::new(PointPillars::new(&cfg.model, &device).unwrap().with_post(cfg.post.clone()));
        let names = cfg.model.class_names();
        let opts = LoadOptions { class_names: &names, fov_filter: false, limit: 0 };
        let (n, batch) = (7, 2);
        let (src, sub) = (Noise(n), subdirs(n));
        let tmp = tempfile::tempdir().unwrap();

        let all = load(&src, "noise", &opts).unwrap();
        let dets = predict_frames(&model, &all.frames, batch).unwrap();
        let one = tmp.path().join("one");
        write_predictions_in(&one, &all.frames, &dets, &names, Some(&sub)).unwrap();
        let expected = files(&one);
        let total: usize = dets.iter().map(Vec::len).sum();
        assert_eq!(expected.len(), n, "{:?}", expected.keys());
        assert!(total > 0, "the untrained network detects something to compare");

        for chunk in [2, 4, 6, 100] {
            let out = tmp.path().join(format!("chunk{chunk}"));
            let target = Target { out_dir: &out, subdirs: Some(&sub) };
            let r = predict_stream(&model, &src, "noise", &opts, batch, chunk, &target).unwrap();
            assert_eq!((r.frames, r.detections), (n, total), "chunk {chunk}");
            assert!(files(&out) == expected, "chunk {chunk}: the files differ from one pass's");
        }

        let target = Target { out_dir: &tmp.path().join("empty"), subdirs: None };
        let e = predict_stream(&model, &Noise(0), "noise", &opts, batch, 4, &target).unwrap_err();
        assert_eq!(e.to_string(), "noise: no frames to load");
    }
}
