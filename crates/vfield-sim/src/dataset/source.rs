//! The generator as a [`FrameSource`]: frames rendered on demand, in memory, with the labels the written layout
//! holds (what `vfield train` and the tests read without writing a dataset).

use std::path::Path;

use crashd_io::{Frame, FrameMeta, FrameSource, IoError};

use super::{
    DatasetKind, SimError, crashd_calib, kitti_objects, render_crash_pair, render_kitti_frame, render_waymo_frame,
    waymo_calib, waymo_frame_id, waymo_objects,
};
use crate::calib::{IMAGE_SIZE, WAYMO_IMAGE_SIZE};
use crate::scene::StreetConfig;

/// The generator as a [`FrameSource`]: frame `i` is rendered on demand (kitti: street frame `i`; crashd:
/// frame `2s` is damaged scene `s`, `2s + 1` its clean twin; waymo: frame `i` with the id of
/// [`waymo_frame_id`] and its two extra channels), with labels as the written layout holds them.
#[derive(Debug, Clone)]
pub struct SimSource {
    /// Dataset kind.
    pub kind: DatasetKind,
    /// Master seed.
    pub seed: u64,
    /// Frames (crashd: scenes; the source then has twice as many frames).
    pub frames: usize,
    /// Street knobs.
    pub street: StreetConfig,
}

impl FrameSource for SimSource {
    fn len(&self) -> usize {
        match self.kind {
            DatasetKind::Kitti | DatasetKind::Waymo => self.frames,
            DatasetKind::Crashd => 2 * self.frames,
        }
    }

    fn id(&self, i: usize) -> Option<String> {
        (i < self.len()).then(|| match self.kind {
            DatasetKind::Waymo => waymo_frame_id(i, self.frames),
            DatasetKind::Kitti | DatasetKind::Crashd => format!("{i:06}"),
        })
    }

    fn load(&self, i: usize) -> Result<Frame, IoError> {
        let here = Path::new("<vfield-sim>");
        let structure = |msg: String| IoError::Structure { path: here.to_path_buf(), msg };
        if i >= self.len() {
            return Err(structure(format!("frame index {i} out of range (0..{})", self.len())));
        }
        let id = self.id(i).unwrap_or_default();
        let err = |e: SimError| structure(e.to_string());
        let (f, calib, image_size) = match self.kind {
            DatasetKind::Kitti => (render_kitti_frame(self.seed, i, &self.street), crashd_calib(), IMAGE_SIZE),
            DatasetKind::Crashd => (
                render_crash_pair(self.seed, i / 2).map(|(d, c)| if i.is_multiple_of(2) { d } else { c }),
                crashd_calib(),
                IMAGE_SIZE,
            ),
            DatasetKind::Waymo => (render_waymo_frame(self.seed, i, &self.street), waymo_calib(), WAYMO_IMAGE_SIZE),
        };
        let (f, calib) = (f.map_err(err)?, calib.map_err(err)?);
        let rig = calib.rig();
        let objects = match self.kind {
            DatasetKind::Kitti => kitti_objects(&f.labels, &rig, false),
            DatasetKind::Crashd => kitti_objects(&f.labels, &rig, true),
            DatasetKind::Waymo => waymo_objects(&f.labels, &rig),
        };
        Ok(Frame {
            id,
            objects,
            points: f.points,
            calib: Some(calib),
            meta: FrameMeta { image_size: Some(image_size), extra: f.extra, ..FrameMeta::default() },
        })
    }
}
