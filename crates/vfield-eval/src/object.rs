//! The evaluator's own input types ([`EvalObject`], [`EvalFrame`]), decoupled from any file format, and the
//! mapping of KITTI camera boxes into the evaluation frame in which every IoU is computed.
//! Details: docs/EVALUATION.md, "Module notes", `object`.

use crashd_io::CameraBox;
use nalgebra::{Point3, Vector3};
use vfield_geom::Box3;

/// The devkit's class name for "ignore detections in this image region".
pub const DONT_CARE: &str = "DontCare";

/// One ground-truth or predicted object as the evaluator needs it.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalObject {
    /// Class name as written in the label (`Car`, `Van`, `DontCare`, ...); compared case-insensitively with the
    /// evaluated class, except `DontCare`, which must be spelled exactly so (as in the Python evaluator).
    pub class_name: String,
    /// Truncation in `[0, 1]` (ground truth only).
    pub truncation: f64,
    /// Occlusion state 0..3 (ground truth only).
    pub occlusion: i32,
    /// Observation angle, radians (used by AOS).
    pub alpha: f64,
    /// 2D image box `[x1, y1, x2, y2]` in pixels; `None` for data without images (CrashD).
    pub bbox2d: Option<[f64; 4]>,
    /// The 3D box in the evaluation frame (docs/EVALUATION.md, "Module notes", `object`); `None` for DontCare
    /// regions.
    pub box3: Option<Box3>,
    /// Detection score; ground truth carries 0.
    pub score: f64,
}

impl EvalObject {
    /// Whether this is a DontCare region.
    #[must_use]
    pub fn is_dont_care(&self) -> bool {
        self.class_name == DONT_CARE
    }

    /// Horizontal distance of the box centre from the frame origin (camera or LiDAR), metres; `None` without a
    /// 3D box. Range bins use it.
    #[must_use]
    pub fn range_m(&self) -> Option<f64> {
        self.box3.map(|b| b.center.x.hypot(b.center.y))
    }

    /// An object from a crashd-io label line, evaluated in the camera frame exactly like the devkit. `with_2d`
    /// keeps the 2D box (KITTI); without it (CrashD, simulator sets without images) the 2D box is dropped and only
    /// the "all" difficulty and range bins apply. A missing score (ground truth, or a prediction file without the
    /// 16th column) reads as 0, as in OpenPCDet's `get_label_anno`.
    #[must_use]
    pub fn from_label(o: &crashd_io::Object, with_2d: bool) -> Self {
        let dont_care = o.class_name == DONT_CARE;
        Self {
            class_name: o.class_name.clone(),
            truncation: o.truncation,
            occlusion: o.occlusion,
            alpha: o.alpha,
            bbox2d: with_2d.then_some(o.bbox2d),
            box3: (!dont_care).then(|| eval_from_camera_box(&o.camera_box)),
            score: o.score.unwrap_or(0.0),
        }
    }

    /// An object from a crashd-io object evaluated in the LiDAR frame (CrashD, or any set whose boxes were read
    /// with a calibration): its [`crashd_io::Object::box3`], no 2D box. `None` when the object has no LiDAR box
    /// (DontCare, or no calibration was attached).
    #[must_use]
    pub fn from_object_lidar(o: &crashd_io::Object) -> Option<Self> {
        let b = o.box3?;
        Some(Self {
            truncation: o.truncation,
            occlusion: o.occlusion,
            alpha: o.alpha,
            ..Self::from_lidar_box(&o.class_name, b, o.score.unwrap_or(0.0))
        })
    }

    /// An object known only by its LiDAR box (CrashD ground truth, a detector's raw output): evaluated in the
    /// LiDAR frame, without 2D box, truncation 0, occlusion 0, alpha -10 (the devkit's "no orientation").
    #[must_use]
    pub fn from_lidar_box(class_name: &str, b: Box3, score: f64) -> Self {
        Self {
            class_name: class_name.to_string(),
            truncation: 0.0,
            occlusion: 0,
            alpha: -10.0,
            bbox2d: None,
            box3: Some(b),
            score,
        }
    }
}

/// The KITTI camera-rect box as an upright [`Box3`] in the evaluation frame `(x_cam, z_cam, -y_cam)`.
#[must_use]
pub fn eval_from_camera_box(c: &CameraBox) -> Box3 {
    let (h, w, l) = (c.dims_hwl.x, c.dims_hwl.y, c.dims_hwl.z);
    Box3 {
        center: Point3::new(c.location.x, c.location.z, -c.location.y + 0.5 * h),
        size: Vector3::new(l, w, h),
        // Camera y points down, so a turn by rotation_y about camera y is a turn by -rotation_y about +z_eval.
        yaw: -c.rotation_y,
    }
}

/// The inverse of [`eval_from_camera_box`].
#[must_use]
pub fn camera_box_from_eval(b: &Box3) -> CameraBox {
    CameraBox {
        location: Point3::new(b.center.x, -(b.center.z - 0.5 * b.size.z), b.center.y),
        dims_hwl: Vector3::new(b.size.z, b.size.y, b.size.x),
        rotation_y: -b.yaw,
    }
}

/// Ground truth and predictions of one frame.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EvalFrame {
    /// Frame id (file stem), used in per-frame lists and to pair clean / deformed frames for ASR.
    pub id: String,
    /// Ground-truth objects, DontCare regions included.
    pub gt: Vec<EvalObject>,
    /// Predictions.
    pub dt: Vec<EvalObject>,
    /// Group labels of the frame for breakdowns (for CrashD: `normal/clean`, `rare/crash`,
    /// `normal/linear/light/crash`, ...; see [`crate::breakdown`]). Empty for plain KITTI.
    pub groups: Vec<String>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use vfield_geom::iou::{iou_3d, iou_bev};

    #[track_caller]
    fn close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-12, "{a} vs {b}");
    }

    fn cam(x: f64, y: f64, z: f64, h: f64, w: f64, l: f64, ry: f64) -> CameraBox {
        CameraBox { location: Point3::new(x, y, z), dims_hwl: Vector3::new(h, w, l), rotation_y: ry }
    }

    /// The devkit's BEV corners: `rbbox_to_corners` of second.pytorch / mmdet3d (x, z plane, clockwise turn).
    fn devkit_bev_corners(c: &CameraBox) -> [[f64; 2]; 4] {
        let (l, w) = (c.dims_hwl.z, c.dims_hwl.y);
        let (s, co) = c.rotation_y.sin_cos();
        let xs = [-l / 2.0, -l / 2.0, l / 2.0, l / 2.0];
        let ys = [-w / 2.0, w / 2.0, w / 2.0, -w / 2.0];
        let mut out = [[0.0; 2]; 4];
        for i in 0..4 {
            out[i] = [co * xs[i] + s * ys[i] + c.location.x, -s * xs[i] + co * ys[i] + c.location.z];
        }
        out
    }

    #[test]
    fn footprint_matches_the_devkit_corners() {
        for ry in [0.0, 0.3, -1.2, std::f64::consts::FRAC_PI_2, 3.0] {
            let c = cam(2.0, 1.6, 15.0, 1.5, 1.7, 4.1, ry);
            let b = eval_from_camera_box(&c);
            let ours = b.bev_corners();
            for d in devkit_bev_corners(&c) {
                // Same rectangle: every devkit corner is one of ours.
                assert!(
                    ours.iter().any(|p| (p.x - d[0]).abs() < 1e-12 && (p.y - d[1]).abs() < 1e-12),
                    "ry {ry}: devkit corner {d:?} not in {ours:?}"
                );
            }
        }
    }

    #[test]
    fn height_runs_up_from_the_bottom_centre() {
        // Camera y down: bottom at y = 1.6, top at y = 1.6 - 1.5 = 0.1, so z_eval spans -1.6 .. -0.1.
        let b = eval_from_camera_box(&cam(0.0, 1.6, 10.0, 1.5, 1.6, 4.0, 0.0));
        close(b.bottom_z(), -1.6);
        close(b.top_z(), -0.1);
    }

    #[test]
    fn identical_boxes_overlap_fully_at_every_yaw() {
        // The Python evaluator's float32 kernel gives 0 or 1/3 here at most yaws; ours must give 1.
        for k in 0..25 {
            let ry = -std::f64::consts::PI + std::f64::consts::TAU * f64::from(k) / 24.0;
            let b = eval_from_camera_box(&cam(2.0, 1.65, 20.0, 1.5, 1.6, 3.9, ry));
            close(iou_bev(&b, &b), 1.0);
            close(iou_3d(&b, &b), 1.0);
        }
    }

    #[test]
    fn round_trip() {
        let c = cam(-3.2, 1.7, 22.5, 1.4, 1.6, 3.9, -2.1);
        let back = camera_box_from_eval(&eval_from_camera_box(&c));
        close(back.location.x, c.location.x);
        close(back.location.y, c.location.y);
        close(back.location.z, c.location.z);
        close(back.rotation_y, c.rotation_y);
        assert_eq!(back.dims_hwl, c.dims_hwl);
    }

    #[test]
    fn hand_computed_overlaps() {
        // Two axis-aligned cars (ry = 0: length along camera x), shifted by 1 m along x: BEV inter 3 x 2 = 6,
        // union 8 + 8 - 6 = 10. Heights: a spans y 0..2 (bottom 2), b spans 1..2 (bottom 2, h 1): z overlap 1,
        // volumes 16 and 8, inter 6, union 18.
        let a = eval_from_camera_box(&cam(0.0, 2.0, 10.0, 2.0, 2.0, 4.0, 0.0));
        let b = eval_from_camera_box(&cam(1.0, 2.0, 10.0, 1.0, 2.0, 4.0, 0.0));
        close(iou_bev(&a, &b), 0.6);
        close(iou_3d(&a, &b), 6.0 / 18.0);
        // The same pair turned by ry = pi/2 about camera y together with their offset keeps the overlap.
        let a2 = eval_from_camera_box(&cam(0.0, 2.0, 10.0, 2.0, 2.0, 4.0, std::f64::consts::FRAC_PI_2));
        let b2 = eval_from_camera_box(&cam(0.0, 2.0, 9.0, 1.0, 2.0, 4.0, std::f64::consts::FRAC_PI_2));
        close(iou_bev(&a2, &b2), 0.6);
        // The offset the other way along the length gives the same overlap.
        let b3 = eval_from_camera_box(&cam(0.0, 2.0, 11.0, 1.0, 2.0, 4.0, std::f64::consts::FRAC_PI_2));
        close(iou_bev(&a2, &b3), 0.6);
    }
}
