//! `Frame` (one LiDAR sweep with its objects and calibration) and `FrameSource`, the seam every dataset reader
//! (KITTI, CrashD, Waymo-in-KITTI-format, the simulator) implements.

use std::path::PathBuf;

use crate::twin::CrashdFrameInfo;
use crate::{Calib, IoError, Object};

/// One frame: points in the LiDAR frame, objects (with `box3` in the LiDAR frame when known), calibration.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Frame {
    /// Frame id as the dataset names it (`000001`, CrashD's `frame`, Waymo's `1000000`).
    pub id: String,
    /// `[x, y, z, intensity]` in the LiDAR frame, metres.
    pub points: Vec<[f32; 4]>,
    /// Ground-truth (or predicted) objects.
    pub objects: Vec<Object>,
    /// Calibration, when the dataset has one (CrashD uses [`Calib::nominal_kitti`] unless told otherwise).
    pub calib: Option<Calib>,
    /// Everything else a reader learned about the frame.
    pub meta: FrameMeta,
}

/// Channels past the fourth (Waymo's elongation...), `width` values per point, row-major, in point order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ExtraChannels {
    /// Values per point.
    pub width: usize,
    /// `points.len() * width` values.
    pub data: Vec<f32>,
}

/// Side information of a frame.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FrameMeta {
    /// The point-cloud file the points came from.
    pub lidar_path: Option<PathBuf>,
    /// Image size `(width, height)` in pixels, from the PNG header of `image_2` when present.
    pub image_size: Option<(u32, u32)>,
    /// KITTI road plane `(a, b, c, d)` from `planes/` in the rectified camera frame, when present.
    pub plane: Option<[f64; 4]>,
    /// Points dropped for non-finite coordinates (only under [`crate::NonFinitePolicy::Drop`]).
    pub dropped_non_finite: usize,
    /// Points removed by a filter (camera field of view, transfer crop).
    pub filtered_points: usize,
    /// Channels past the fourth, when the reader keeps them.
    pub extra: Option<ExtraChannels>,
    /// Category and twin, for frames of a twinned dataset (CrashD); filled in by the CrashD reader.
    pub crashd: Option<CrashdFrameInfo>,
    /// Non-fatal findings (corner / box mismatch, missing optional file...), each naming the file.
    pub warnings: Vec<String>,
}

/// An indexed set of frames.
///
/// Design note: indices are dense `0..len()`; `load` does all the IO for one frame so callers can load in parallel
/// (the trait is `Sync`), see [`load_all`].
pub trait FrameSource: Send + Sync {
    /// Number of frames.
    fn len(&self) -> usize;
    /// Whether there are no frames.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The id of frame `i`, `None` past the end.
    fn id(&self, i: usize) -> Option<String>;
    /// Loads frame `i`.
    ///
    /// # Errors
    /// [`IoError`] naming the file that failed; an index past the end is [`IoError::Structure`].
    fn load(&self, i: usize) -> Result<Frame, IoError>;
}

/// Loads every frame of `source` in parallel (rayon), in index order.
pub fn load_all<S: FrameSource + ?Sized>(source: &S) -> Vec<Result<Frame, IoError>> {
    use rayon::prelude::*;
    (0..source.len()).into_par_iter().map(|i| source.load(i)).collect()
}

pub(crate) fn out_of_range(root: &std::path::Path, i: usize, len: usize) -> IoError {
    IoError::structure(root, format!("frame index {i} out of range (0..{len})"))
}
