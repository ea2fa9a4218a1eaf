//! Frames as the detector consumes them, from any [`FrameSource`] (a KITTI, CrashD or Waymo-format directory, the
//! simulator's generator): training [`Sample`]s of the configured classes, and [`LabelledFrame`]s that keep the
//! labels, calibration and image size that evaluation and prediction files need.

use crashd_io::{Calib, FrameSource, Object};
use vfield_geom::Box3;

/// One training sample: points and the objects of the configured classes, LiDAR frame.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Sample {
    /// Frame id.
    pub id: String,
    /// `[x, y, z, intensity]`.
    pub points: Vec<[f32; 4]>,
    /// Object boxes.
    pub boxes: Vec<Box3>,
    /// Class index of each box.
    pub classes: Vec<usize>,
}

/// A frame with what evaluation and KITTI-format output need besides the sample.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelledFrame {
    /// Points and the boxes of the detected classes.
    pub sample: Sample,
    /// Every label of the frame (DontCare, Van and the rest included), for evaluation.
    pub objects: Vec<Object>,
    /// Calibration, when known.
    pub calib: Option<Calib>,
    /// Image size, when known.
    pub image_size: Option<(u32, u32)>,
}

/// Errors loading frames.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// crashd-io failed on a file.
    #[error(transparent)]
    Io(#[from] crashd_io::IoError),
    /// The source holds no frame (after the limit).
    #[error("{source_name}: no frames to load")]
    Empty {
        /// The source, as the caller names it (a path, `sim kitti seed 7`).
        source_name: String,
    },
}

/// How [`load`] turns frames into samples.
#[derive(Debug, Clone, Copy)]
pub struct LoadOptions<'a> {
    /// The detected classes (KITTI spelling, matched case-insensitively, so CrashD's `car` is a `Car`).
    pub class_names: &'a [String],
    /// Drop the points outside the camera's field of view (as OpenPCDet's KITTI loader does); a frame without
    /// calibration keeps its points and gets a warning.
    pub fov_filter: bool,
    /// Keep only the first frames (0: all).
    pub limit: usize,
}

/// What [`load`] read.
#[derive(Debug, Clone, PartialEq)]
pub struct Loaded {
    /// The frames, in source order.
    pub frames: Vec<LabelledFrame>,
    /// The readers' and the loader's non-fatal findings, each naming its frame or file.
    pub warnings: Vec<String>,
}

/// A sample from labelled objects: boxes of the classes in `class_names` (case-insensitively, as in
/// [`LoadOptions::class_names`]) with a LiDAR box.
#[must_use]
pub fn sample_from(id: &str, points: Vec<[f32; 4]>, objects: &[Object], class_names: &[String]) -> Sample {
    let mut boxes = Vec::new();
    let mut classes = Vec::new();
    for o in objects {
        let Some(b) = o.box3 else { continue };
        if let Some(c) = class_names.iter().position(|n| n.eq_ignore_ascii_case(&o.class_name)) {
            boxes.push(b);
            classes.push(c);
        }
    }
    Sample { id: id.to_string(), points, boxes, classes }
}

/// Loads the frames of `source` in parallel, in its order.
///
/// # Errors
/// [`DataError::Io`] for the first unreadable frame, [`DataError::Empty`] when nothing is left; `source_name`
/// names the source in that message.
pub fn load(source: &dyn FrameSource, source_name: &str, opts: &LoadOptions<'_>) -> Result<Loaded, DataError> {
    let n = if opts.limit == 0 { source.len() } else { source.len().min(opts.limit) };
    let loaded = load_range(source, 0..n, opts)?;
    if loaded.frames.is_empty() {
        return Err(DataError::Empty { source_name: source_name.to_string() });
    }
    Ok(loaded)
}

/// Frames `range` of `source` (read side by side), as [`load`] reads them but without its limit and without
/// refusing an empty range: what a caller that streams a large source chunk by chunk reads at each step.
///
/// # Errors
/// [`DataError::Io`] naming the first frame that could not be read.
pub fn load_range(
    source: &dyn FrameSource,
    range: std::ops::Range<usize>,
    opts: &LoadOptions<'_>,
) -> Result<Loaded, DataError> {
    use rayon::prelude::*;
    let read: Result<Vec<(LabelledFrame, Vec<String>)>, crashd_io::IoError> = range
        .into_par_iter()
        .map(|i| {
            let mut f = source.load(i)?;
            if opts.fov_filter && !crashd_io::kitti::apply_fov_filter(&mut f, crashd_io::kitti::DEFAULT_IMAGE_SIZE) {
                f.meta.warnings.push(format!("{}: no calibration, camera field-of-view filter skipped", f.id));
            }
            let sample = sample_from(&f.id, f.points, &f.objects, opts.class_names);
            let frame = LabelledFrame { sample, objects: f.objects, calib: f.calib, image_size: f.meta.image_size };
            Ok((frame, f.meta.warnings))
        })
        .collect();
    let read = read?;
    let mut frames = Vec::with_capacity(read.len());
    let mut warnings = Vec::new();
    for (f, w) in read {
        frames.push(f);
        warnings.extend(w);
    }
    // A reader that filtered already (KittiDir with its own filter) warns the same way: say it once.
    warnings.dedup();
    Ok(Loaded { frames, warnings })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crashd_io::{Frame, IoError};

    /// Frames held in memory: any `FrameSource` trains and predicts, not only a KITTI tree.
    struct Memory(Vec<Frame>);

    impl FrameSource for Memory {
        fn len(&self) -> usize {
            self.0.len()
        }
        fn id(&self, i: usize) -> Option<String> {
            self.0.get(i).map(|f| f.id.clone())
        }
        fn load(&self, i: usize) -> Result<Frame, IoError> {
            self.0
                .get(i)
                .cloned()
                .ok_or_else(|| IoError::Missing { path: "<memory>".into(), what: format!("frame {i}") })
        }
    }

    fn frame(id: &str, class: &str) -> Frame {
        let mut o = Object::from_lidar_box(
            class,
            &Box3::new([10.0, 0.0, -1.0], [4.0, 1.7, 1.5], 0.2),
            &Calib::nominal_kitti().rig(),
            None,
            None,
        );
        o.class_name = class.to_string();
        Frame { id: id.into(), points: vec![[10.0, 0.0, -1.0, 0.5]], objects: vec![o], ..Frame::default() }
    }

    #[test]
    fn loads_any_source_with_its_classes_and_warnings() {
        let src = Memory(vec![frame("a", "car"), frame("b", "Pedestrian"), frame("c", "Car")]);
        let names = ["Car".to_string()];
        let opts = LoadOptions { class_names: &names, fov_filter: true, limit: 2 };
        let got = load(&src, "memory", &opts).unwrap();
        assert_eq!(got.frames.len(), 2);
        assert_eq!(got.frames[0].sample.classes, vec![0], "CrashD's lower-case `car` is a Car");
        assert!(got.frames[1].sample.boxes.is_empty(), "a pedestrian is not a detected class");
        assert_eq!(got.warnings.len(), 2, "{:?}", got.warnings);
        assert!(got.warnings[0].starts_with("a: no calibration"), "{:?}", got.warnings);
        let empty = Memory(Vec::new());
        let e = load(&empty, "memory", &opts).unwrap_err();
        assert_eq!(e.to_string(), "memory: no frames to load");
    }

    /// A range reads exactly its frames, in order, with their warnings; an empty one is no error (a streaming
    /// caller decides what an empty source is), and a range past the source's end names the missing frame.
    #[test]
    fn a_range_reads_its_frames() {
        let src = Memory(vec![frame("a", "car"), frame("b", "Car"), frame("c", "Car")]);
        let names = ["Car".to_string()];
        let opts = LoadOptions { class_names: &names, fov_filter: true, limit: 0 };
        let got = load_range(&src, 1..3, &opts).unwrap();
        let ids: Vec<&str> = got.frames.iter().map(|f| f.sample.id.as_str()).collect();
        assert_eq!(ids, ["b", "c"]);
        assert_eq!(got.warnings.len(), 2, "{:?}", got.warnings);
        assert!(got.warnings[0].starts_with("b: no calibration"), "{:?}", got.warnings);
        assert_eq!(got.frames, load(&src, "memory", &opts).unwrap().frames[1..]);
        let none = load_range(&src, 2..2, &opts).unwrap();
        assert!(none.frames.is_empty() && none.warnings.is_empty());
        let e = load_range(&src, 2..4, &opts).unwrap_err();
        assert!(e.to_string().contains("frame 3"), "{e}");
    }
}
