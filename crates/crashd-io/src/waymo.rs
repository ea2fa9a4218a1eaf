//! Waymo in the common KITTI-format conversion (mmdetection3d): 6 floats per point, labels of the front camera,
//! boxes from the info pickle when there are no label files; and the transfer transform for KITTI-trained models.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use vfield_geom::Box3;

use crate::infos::{InfoFrame, read_infos};
use crate::kitti::{KittiDir, KittiOptions, retain_with_extra};
use crate::{BinOptions, Frame, FrameSource, IoError, Object};

/// The crop and shift that make a Waymo scene look like what a KITTI-trained detector expects (SPEC section 4):
/// keep `min_ahead_m <= x <= max_ahead_m` and `|y| <= max_side_m`, then lower everything by `lower_m` (the Waymo
/// LiDAR frame has its origin near the ground, KITTI's is 1.73 m above it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TransferTransform {
    /// Nearest x kept, metres.
    pub min_ahead_m: f64,
    /// Farthest x kept, metres (default 70).
    pub max_ahead_m: f64,
    /// Largest |y| kept, metres (default 40).
    pub max_side_m: f64,
    /// Subtracted from every z, metres (default 1.6).
    pub lower_m: f64,
}

impl Default for TransferTransform {
    fn default() -> Self {
        Self { min_ahead_m: 0.0, max_ahead_m: 70.0, max_side_m: 40.0, lower_m: 1.6 }
    }
}

impl TransferTransform {
    /// Whether a LiDAR-frame (x, y) lies in the crop.
    #[must_use]
    pub fn keeps(&self, x: f64, y: f64) -> bool {
        x >= self.min_ahead_m && x <= self.max_ahead_m && y.abs() <= self.max_side_m
    }

    /// Crops and lowers the points and the LiDAR boxes of a frame. Objects whose box centre leaves the crop are
    /// removed; objects without a LiDAR box (DontCare) are kept. Camera boxes and 2D boxes describe the image and
    /// are left as they are, and the calibration follows the lowered LiDAR frame ([`crate::Calib::with_lidar_lowered`]):
    /// a box found in the transformed frame and written through it is a box of the original camera frame, where
    /// the dataset's labels are.
    pub fn apply(&self, frame: &mut Frame) {
        frame.calib = frame.calib.map(|c| c.with_lidar_lowered(self.lower_m));
        let keep: Vec<bool> = frame.points.iter().map(|p| self.keeps(f64::from(p[0]), f64::from(p[1]))).collect();
        let before = frame.points.len();
        retain_with_extra(&mut frame.points, frame.meta.extra.as_mut(), &keep);
        frame.meta.filtered_points += before - frame.points.len();
        #[allow(clippy::cast_possible_truncation)]
        let dz = self.lower_m as f32;
        for p in &mut frame.points {
            p[2] -= dz;
        }
        frame.objects.retain(|o| o.box3.is_none_or(|b| self.keeps(b.center.x, b.center.y)));
        for o in &mut frame.objects {
            if let Some(b) = &mut o.box3 {
                b.center.z -= self.lower_m;
            }
        }
    }

    /// Crops and lowers one box; `None` when its centre leaves the crop.
    #[must_use]
    pub fn apply_box(&self, b: &Box3) -> Option<Box3> {
        self.keeps(b.center.x, b.center.y).then(|| {
            let mut out = *b;
            out.center.z -= self.lower_m;
            out
        })
    }
}

/// The image size of the Waymo Open Dataset's front camera (`image_0`), pixels: what a frame without an image
/// file or an info pickle is given.
pub const WAYMO_FRONT_IMAGE_SIZE: (u32, u32) = (1920, 1280);

/// How to read a Waymo KITTI-format directory.
#[derive(Debug, Clone, PartialEq)]
pub struct WaymoOptions {
    /// Split name or file, as for KITTI.
    pub split: Option<String>,
    /// Point layout (6 floats, extra channels kept by default).
    pub bin: BinOptions,
    /// The transfer transform, applied on load when set.
    pub transfer: Option<TransferTransform>,
}

impl Default for WaymoOptions {
    fn default() -> Self {
        Self { split: None, bin: BinOptions::waymo(), transfer: None }
    }
}

/// A Waymo KITTI-format directory (`training/velodyne/*.bin` with 6 floats per point, `label_0` or `label_all`,
/// `calib`, `image_0`; and/or the `waymo_infos_*.pkl` of mmdetection3d at the root).
#[derive(Debug)]
pub struct WaymoDir {
    kitti: KittiDir,
    infos: HashMap<String, InfoFrame>,
    has_labels: bool,
    transfer: Option<TransferTransform>,
    info_files: Vec<PathBuf>,
}

impl WaymoDir {
    /// Opens the directory. Info pickles `waymo_infos_*.pkl` at the root supply boxes when there are no label
    /// files; they are matched to frames by their `lidar_path`.
    ///
    /// # Errors
    /// As [`KittiDir::open`]; an info pickle that fails to decode.
    pub fn open(root: &Path, opts: WaymoOptions) -> Result<Self, IoError> {
        let frames_dir = if root.join("velodyne").is_dir() { root.to_path_buf() } else { root.join("training") };
        let label_dir =
            ["label_0", "label_all", "label_2"].into_iter().find(|d| frames_dir.join(d).is_dir()).unwrap_or("label_0");
        let kopts = KittiOptions {
            split: opts.split.clone(),
            subdir: "training".to_string(),
            bin: opts.bin,
            fov_filter: false,
            read_image_size: true,
            label_dir: label_dir.to_string(),
            image_dir: "image_0".to_string(),
            // Labels may come from the info pickles instead of label files: checked below, per frame.
            require_annotations: false,
        };
        let kitti = KittiDir::open(root, kopts)?;
        let has_labels = kitti.frames_dir().join(label_dir).is_dir();
        let mut infos = HashMap::new();
        let mut info_files = Vec::new();
        if let Ok(rd) = std::fs::read_dir(root) {
            let mut files: Vec<PathBuf> = rd
                .filter_map(Result::ok)
                .map(|e| e.path())
                .filter(|p| {
                    p.file_name()
                        .and_then(|n| n.to_str())
                        .is_some_and(|n| n.starts_with("waymo_infos_") && n.ends_with(".pkl"))
                })
                .collect();
            files.sort();
            for f in files {
                for info in read_infos(&f)? {
                    let stem = info
                        .lidar_path
                        .as_deref()
                        .and_then(|p| Path::new(p).file_stem())
                        .and_then(|s| s.to_str())
                        .map_or_else(|| info.id.clone(), str::to_string);
                    infos.insert(stem, info);
                }
                info_files.push(f);
            }
        }
        Ok(Self { kitti, infos, has_labels, transfer: opts.transfer, info_files })
    }

    /// The info pickles that were read.
    #[must_use]
    pub fn info_files(&self) -> &[PathBuf] {
        &self.info_files
    }

    /// The underlying KITTI-layout reader.
    #[must_use]
    pub fn kitti(&self) -> &KittiDir {
        &self.kitti
    }
}

impl FrameSource for WaymoDir {
    fn len(&self) -> usize {
        self.kitti.len()
    }
    fn id(&self, i: usize) -> Option<String> {
        self.kitti.id(i)
    }
    fn load(&self, i: usize) -> Result<Frame, IoError> {
        let mut f = self.kitti.load(i)?;
        if !self.has_labels
            && let Some(info) = self.infos.get(&f.id)
        {
            f.objects = info
                .objects
                .iter()
                .filter_map(|o| {
                    let b = o.box_lidar?;
                    let rig = info.rig.unwrap_or_else(|| crate::Calib::nominal_kitti().rig());
                    let mut obj = Object::from_lidar_box(&o.name, &b, &rig, None, None);
                    if let Some(bb) = o.bbox2d {
                        obj.bbox2d = bb;
                    }
                    Some(obj)
                })
                .collect();
            if f.meta.image_size.is_none() {
                f.meta.image_size = info.image_size;
            }
            // the "missing calibration" warning is expected for the mmdetection3d sample without calib files
            f.meta.warnings.retain(|w| !w.contains("missing calibration"));
        }
        // No image file and no info pickle to give its size: the front camera's of the Waymo Open Dataset
        // (`label_0` is its), not KITTI's 1242 x 375, which would crop a camera-view filter to the rows above its
        // principal point.
        if f.meta.image_size.is_none() {
            f.meta.image_size = Some(WAYMO_FRONT_IMAGE_SIZE);
        }
        if let Some(t) = &self.transfer {
            t.apply(&mut f);
        }
        Ok(f)
    }
}
