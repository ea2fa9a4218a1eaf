//! `Object`: one annotated (or predicted) object of a frame, as a KITTI label line says it, plus its LiDAR box.
//! `Class` is a convenience view of the class name, which is always kept verbatim.

use nalgebra::{Point3, Vector3};
use vfield_geom::Box3;

use crate::camera::{CameraBox, CameraRig, observation_angle};

/// The KITTI object classes, plus `Other` for any name KITTI does not define (kept verbatim in
/// [`Object::class_name`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
pub enum Class {
    /// `Car`
    Car,
    /// `Van`
    Van,
    /// `Truck`
    Truck,
    /// `Pedestrian`
    Pedestrian,
    /// `Person_sitting`
    PersonSitting,
    /// `Cyclist`
    Cyclist,
    /// `Tram`
    Tram,
    /// `Misc`
    Misc,
    /// `DontCare`: a region to ignore in evaluation, with no valid 3D box.
    DontCare,
    /// Any other name (Waymo's `Sign`, CrashD's `car` lower-cased is mapped to `Car`...).
    Other,
}

impl Class {
    /// Parses a KITTI class name. Exact KITTI spelling, plus the lower-case spellings other converters write
    /// (`car` in CrashD's pickles, `pedestrian`, `cyclist`).
    #[must_use]
    pub fn from_name(name: &str) -> Self {
        match name {
            "Car" | "car" => Self::Car,
            "Van" | "van" => Self::Van,
            "Truck" | "truck" => Self::Truck,
            "Pedestrian" | "pedestrian" => Self::Pedestrian,
            "Person_sitting" => Self::PersonSitting,
            "Cyclist" | "cyclist" => Self::Cyclist,
            "Tram" | "tram" => Self::Tram,
            "Misc" | "misc" => Self::Misc,
            "DontCare" => Self::DontCare,
            _ => Self::Other,
        }
    }

    /// The KITTI spelling; `None` for [`Class::Other`].
    #[must_use]
    pub fn kitti_name(self) -> Option<&'static str> {
        Some(match self {
            Self::Car => "Car",
            Self::Van => "Van",
            Self::Truck => "Truck",
            Self::Pedestrian => "Pedestrian",
            Self::PersonSitting => "Person_sitting",
            Self::Cyclist => "Cyclist",
            Self::Tram => "Tram",
            Self::Misc => "Misc",
            Self::DontCare => "DontCare",
            Self::Other => return None,
        })
    }
}

/// One object: a parsed KITTI label line (15 columns, 16 with a score) and, when the calibration is known, its box
/// in the LiDAR frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    /// Class name exactly as written (column 1).
    pub class_name: String,
    /// Truncation in `[0, 1]` (column 2); `-1` for DontCare.
    pub truncation: f64,
    /// Occlusion state 0..3 (column 3); `-1` for DontCare.
    pub occlusion: i32,
    /// Observation angle in radians (column 4).
    pub alpha: f64,
    /// 2D box in the left colour image, pixels `[x1, y1, x2, y2]` (columns 5-8).
    pub bbox2d: [f64; 4],
    /// The 3D box in the rectified camera frame (columns 9-15: h w l, x y z, rotation_y).
    pub camera_box: CameraBox,
    /// The same box in the LiDAR frame; `None` when the calibration is unknown or the object is DontCare.
    pub box3: Option<Box3>,
    /// Detection score (column 16), for predictions.
    pub score: Option<f64>,
}

impl Object {
    /// The class, from [`Self::class_name`].
    #[must_use]
    pub fn class(&self) -> Class {
        Class::from_name(&self.class_name)
    }

    /// Height of the 2D box in pixels (the KITTI difficulty rules use it).
    #[must_use]
    pub fn bbox_height_px(&self) -> f64 {
        self.bbox2d[3] - self.bbox2d[1]
    }

    /// Fills [`Self::box3`] from the camera box (DontCare stays `None`: its 3D fields are placeholders).
    pub fn attach_rig(&mut self, rig: &CameraRig) {
        self.box3 = (self.class() != Class::DontCare).then(|| rig.velo_from_camera_box(&self.camera_box));
    }

    /// An object from a LiDAR box: the camera box, alpha and (when `image_size` is given) the clipped 2D box come
    /// from `rig`. Truncation and occlusion are set to 0, the score to `score`.
    #[must_use]
    pub fn from_lidar_box(
        class_name: &str,
        b: &Box3,
        rig: &CameraRig,
        image_size: Option<(f64, f64)>,
        score: Option<f64>,
    ) -> Self {
        let camera_box = rig.camera_from_velo_box(b);
        let bbox2d = image_size.and_then(|s| rig.image_box(b, s)).unwrap_or([0.0; 4]);
        Self {
            class_name: class_name.to_string(),
            truncation: 0.0,
            occlusion: 0,
            alpha: observation_angle(&camera_box),
            bbox2d,
            camera_box,
            box3: Some(*b),
            score,
        }
    }

    /// A DontCare region (2D box only, KITTI's placeholder 3D fields).
    #[must_use]
    pub fn dont_care(bbox2d: [f64; 4]) -> Self {
        Self {
            class_name: "DontCare".to_string(),
            truncation: -1.0,
            occlusion: -1,
            alpha: -10.0,
            bbox2d,
            camera_box: CameraBox {
                location: Point3::new(-1000.0, -1000.0, -1000.0),
                dims_hwl: Vector3::new(-1.0, -1.0, -1.0),
                rotation_y: -10.0,
            },
            box3: None,
            score: None,
        }
    }
}
