//! [`CrashdWriter`] -> [`CrashdFolderWriter`]: writes a CrashD-layout dataset (`lidar/*.bin`, `anno/*.npy`, the
//! info pickle), atomically file by file, from several threads; what vfield-sim writes its CrashD sets with.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use vfield_geom::Box3;

use super::INFOS_FILE;
use super::record::{CrashdRecord, corners_of, records_to_value};
use crate::IoError;
use crate::pickle::write_pickle;
use crate::twin::CrashdCategory;

/// One car as the writer takes it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CrashdCar {
    /// The box in the LiDAR frame.
    pub box3: Box3,
    /// KITTI occlusion state.
    pub occluded: i32,
    /// Truncation: an integer in the CrashD format (always 0 in the published data); a fractional value is refused.
    pub truncated: f64,
}

/// Writes a CrashD-layout dataset: one [`CrashdFolderWriter`] per class folder.
#[derive(Debug, Clone)]
pub struct CrashdWriter {
    root: PathBuf,
    corners_f32: bool,
}

impl CrashdWriter {
    /// A writer under `root` (created when absent). Corner arrays are written as `float32`.
    ///
    /// # Errors
    /// [`IoError::Os`] when the folder cannot be created.
    pub fn new(root: &Path) -> Result<Self, IoError> {
        std::fs::create_dir_all(root).map_err(|e| IoError::os(root, e))?;
        Ok(Self { root: root.to_path_buf(), corners_f32: true })
    }

    /// Writes corner arrays as `float64` instead of `float32`.
    #[must_use]
    pub fn with_f64_corners(mut self) -> Self {
        self.corners_f32 = false;
        self
    }

    /// The root folder.
    #[must_use]
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Starts (or continues, overwriting frames with the same id) the class folder of `category`.
    ///
    /// # Errors
    /// [`IoError::Os`] when the folders cannot be created.
    pub fn folder(&self, category: &CrashdCategory) -> Result<CrashdFolderWriter, IoError> {
        let dir = self.root.join(&category.folder);
        for sub in ["lidar", "anno"] {
            let d = dir.join(sub);
            std::fs::create_dir_all(&d).map_err(|e| IoError::os(&d, e))?;
        }
        Ok(CrashdFolderWriter { dir, corners_f32: self.corners_f32, records: Mutex::new(Vec::new()) })
    }
}

/// Writes the frames of one class folder; frames may be written from several threads. [`Self::finish`] writes the
/// info pickle.
#[derive(Debug)]
pub struct CrashdFolderWriter {
    dir: PathBuf,
    corners_f32: bool,
    records: Mutex<Vec<CrashdRecord>>,
}

impl CrashdFolderWriter {
    /// The class folder.
    #[must_use]
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Writes `lidar/<id>.bin` and `anno/<id>.npy` (atomically) and keeps the cars' records for the pickle.
    ///
    /// # Errors
    /// [`IoError::Unwritable`] for an id that is empty or holds a path separator, a non-finite box, a negative box
    /// size, or a truncation that is not an integer (the format's `truncated` is an int); [`IoError::Os`] from the
    /// writes.
    pub fn write_frame(&self, frame_id: &str, points: &[[f32; 4]], cars: &[CrashdCar]) -> Result<(), IoError> {
        if frame_id.is_empty() || frame_id.contains(['/', '\\']) || frame_id.starts_with('.') {
            return Err(IoError::Unwritable { path: self.dir.clone(), msg: format!("bad frame id {frame_id:?}") });
        }
        let npy = self.dir.join("anno").join(format!("{frame_id}.npy"));
        if let Some(c) = cars.iter().find(|c| !c.box3.to_array().iter().all(|v| v.is_finite())) {
            return Err(IoError::Unwritable { path: npy, msg: format!("non-finite box {:?}", c.box3) });
        }
        if let Some(c) = cars.iter().find(|c| c.box3.size.iter().any(|v| *v < 0.0)) {
            return Err(IoError::Unwritable { path: npy, msg: format!("negative box size {:?}", c.box3) });
        }
        if let Some(c) = cars.iter().find(|c| c.truncated.fract() != 0.0 || !c.truncated.is_finite()) {
            let msg =
                format!("truncated = {} is not an integer (the CrashD format's `truncated` is an int)", c.truncated);
            return Err(IoError::Unwritable { path: self.dir.join(INFOS_FILE), msg });
        }
        crate::write_velodyne_bin(&self.dir.join("lidar").join(format!("{frame_id}.bin")), points)?;
        let corners: Vec<[[f64; 3]; 8]> = cars.iter().map(|c| corners_of(&c.box3)).collect();
        crate::npy::write_corners_npy(&npy, &corners, self.corners_f32)?;
        let recs = cars.iter().map(|c| CrashdRecord::from_box(frame_id, &c.box3, c.occluded, c.truncated));
        let mut guard = self
            .records
            .lock()
            .map_err(|_| IoError::Unwritable { path: self.dir.clone(), msg: "a writer thread panicked".to_string() })?;
        guard.retain(|r| r.frame != frame_id);
        guard.extend(recs);
        Ok(())
    }

    /// Writes `crashd_infos_kittiformat.pkl` (records sorted by frame id, file order within a frame) and returns
    /// its path.
    ///
    /// # Errors
    /// [`IoError::Os`] from the write.
    pub fn finish(self) -> Result<PathBuf, IoError> {
        let mut recs = self.records.into_inner().unwrap_or_else(std::sync::PoisonError::into_inner);
        recs.sort_by(|a, b| a.frame.cmp(&b.frame));
        let path = self.dir.join(INFOS_FILE);
        write_pickle(&path, &records_to_value(&recs))?;
        Ok(path)
    }
}
