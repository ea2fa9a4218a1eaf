//! Predictions in the KITTI result format (16 columns, one file per frame): LiDAR boxes are converted to camera
//! boxes, the 2D box comes from projecting the 3D box with P2 and clipping to the image, alpha from the camera box.

use std::path::{Path, PathBuf};

use vfield_geom::Box3;

use crate::{Calib, IoError, Object};

/// One detection in the LiDAR frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    /// Class name as the evaluator expects it (`Car`).
    pub class_name: String,
    /// Box in the LiDAR frame.
    pub box3: Box3,
    /// Confidence.
    pub score: f64,
}

/// The result-format object of a prediction: camera box from `calib`, 2D box projected with P2 and clipped to
/// `image_size`, KITTI alpha, truncation and occlusion `-1` (unknown, as OpenPCDet writes them). `None` when the
/// box has a corner behind the camera or does not reach into the image: such a detection can never match a KITTI
/// ground truth, and the devkit would read a degenerate 2D box.
#[must_use]
pub fn prediction_to_object(p: &Prediction, calib: &Calib, image_size: (u32, u32)) -> Option<Object> {
    let rig = calib.rig();
    let bbox2d = rig.image_box(&p.box3, (f64::from(image_size.0), f64::from(image_size.1)))?;
    let mut o = Object::from_lidar_box(&p.class_name, &p.box3, &rig, None, Some(p.score));
    o.bbox2d = bbox2d;
    o.truncation = -1.0;
    o.occlusion = -1;
    Some(o)
}

/// Writes the result file of one frame (`dir/<frame_id>.txt`, atomically; an empty file when nothing is left).
/// Returns the path and how many predictions were dropped for lying outside the image.
///
/// # Errors
/// [`IoError::Unwritable`] for a non-finite box or score, a negative box size or a class name with whitespace
/// (nothing is written then); [`IoError::Os`].
pub fn write_predictions(
    dir: &Path,
    frame_id: &str,
    preds: &[Prediction],
    calib: &Calib,
    image_size: (u32, u32),
) -> Result<(PathBuf, usize), IoError> {
    let path = dir.join(format!("{frame_id}.txt"));
    // Checked before the image filter, so that a negative size is an error even where the box leaves the image.
    if let Some((k, p)) = preds.iter().enumerate().find(|(_, p)| p.box3.size.iter().any(|v| *v < 0.0)) {
        return Err(IoError::Unwritable {
            path,
            msg: format!(
                "prediction {k} ({}) has a negative size (l, w, h) {:?}",
                p.class_name,
                p.box3.size.as_slice()
            ),
        });
    }
    let objects: Vec<Object> = preds.iter().filter_map(|p| prediction_to_object(p, calib, image_size)).collect();
    let dropped = preds.len() - objects.len();
    crate::write_label_file(&path, &objects)?;
    Ok((path, dropped))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projects_and_clips() {
        let calib = Calib::nominal_kitti();
        let p = Prediction {
            class_name: "Car".into(),
            box3: Box3::new([15.0, 2.0, -0.9], [3.9, 1.6, 1.5], 0.3),
            score: 0.87,
        };
        let o = prediction_to_object(&p, &calib, (1242, 375)).unwrap();
        assert_eq!(o.score, Some(0.87));
        assert!(o.bbox2d[0] >= 0.0 && o.bbox2d[2] <= 1241.0 && o.bbox2d[3] > o.bbox2d[1]);
        // the camera box converts back to the same LiDAR box
        let back = calib.rig().velo_from_camera_box(&o.camera_box);
        assert!((back.center - p.box3.center).norm() < 1e-9);
        // KITTI alpha = rotation_y - atan2(x, z)
        let c = o.camera_box;
        assert!((o.alpha - vfield_geom::wrap_angle(c.rotation_y - c.location.x.atan2(c.location.z))).abs() < 1e-12);
        // behind the sensor: dropped
        let behind = Prediction { box3: Box3::new([-15.0, 0.0, -0.9], [3.9, 1.6, 1.5], 0.0), ..p.clone() };
        assert!(prediction_to_object(&behind, &calib, (1242, 375)).is_none());
        let dir = tempfile::tempdir().unwrap();
        let (path, dropped) = write_predictions(dir.path(), "000001", &[p, behind], &calib, (1242, 375)).unwrap();
        assert_eq!(dropped, 1);
        let text = std::fs::read_to_string(path).unwrap();
        assert_eq!(text.lines().count(), 1);
        assert_eq!(text.split_whitespace().count(), 16);
        assert!(text.starts_with("Car -1 -1 "));
    }

    #[test]
    fn negative_size_is_an_error() {
        let calib = Calib::nominal_kitti();
        let dir = tempfile::tempdir().unwrap();
        let good = Prediction {
            class_name: "Car".into(),
            box3: Box3::new([15.0, 2.0, -0.9], [3.9, 1.6, 1.5], 0.3),
            score: 0.5,
        };
        // behind the camera, so the image filter would have dropped it silently
        let bad = Prediction { box3: Box3::new([-15.0, 0.0, -0.9], [3.9, -1.6, 1.5], 0.0), ..good.clone() };
        let e = write_predictions(dir.path(), "000002", &[good, bad], &calib, (1242, 375)).unwrap_err();
        assert!(matches!(e, IoError::Unwritable { .. }), "{e}");
        assert!(e.to_string().contains("000002.txt") && e.to_string().contains("prediction 1"), "{e}");
        assert!(!dir.path().join("000002.txt").exists());
    }
}
