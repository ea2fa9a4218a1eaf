//! KITTI's camera-rect boxes (`CameraBox`: h, w, l order, bottom centre) and the camera rig that maps them to and
//! from [`Box3`] in the LiDAR frame. They live here, at the edge where KITTI labels and calibrations are parsed, so
//! that vfield-geom keeps only LiDAR-frame geometry.

use nalgebra::{Matrix3, Matrix3x4, Matrix4, Point2, Point3, Vector3};
use vfield_geom::{Box3, wrap_angle};

/// A box as KITTI labels write it, in the rectified camera frame (x right, y down, z forward):
/// `location` is the bottom centre, `dims` are `(h, w, l)` in the label's column order, `rotation_y` about the
/// camera y axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraBox {
    /// Bottom centre in the rectified camera frame, metres.
    pub location: Point3<f64>,
    /// `(h, w, l)`, metres, as in KITTI label columns 9-11.
    pub dims_hwl: Vector3<f64>,
    /// Rotation about the camera's y axis, radians.
    pub rotation_y: f64,
}

/// The rigid transforms between the LiDAR frame and KITTI's rectified camera frame, built from the calibration
/// matrices `R0_rect` and `Tr_velo_to_cam` (parsed by [`crate::calib`]); this type only does the algebra.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraRig {
    /// `rect_from_velo = R0_rect * Tr_velo_to_cam`, homogeneous.
    pub rect_from_velo: Matrix4<f64>,
    /// Its inverse.
    pub velo_from_rect: Matrix4<f64>,
    /// `P2` (3 x 4), the projection of the left colour camera from the rectified frame to pixels.
    pub image_from_rect: Matrix3x4<f64>,
}

/// Error building a [`CameraRig`]: the calibration cannot be inverted.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("R0_rect * Tr_velo_to_cam is not invertible")]
pub struct SingularCalibration;

impl CameraRig {
    /// Builds the rig from `R0_rect` (3 x 3), `Tr_velo_to_cam` (3 x 4) and `P2` (3 x 4).
    ///
    /// # Errors
    /// [`SingularCalibration`] when the combined transform cannot be inverted in floating point: singular, or
    /// so large or ill-conditioned that it or its inverse is not finite.
    pub fn new(
        r0_rect: &Matrix3<f64>,
        cam_from_velo: &Matrix3x4<f64>,
        p2: &Matrix3x4<f64>,
    ) -> Result<Self, SingularCalibration> {
        let mut r0 = Matrix4::identity();
        r0.fixed_view_mut::<3, 3>(0, 0).copy_from(r0_rect);
        let mut tr = Matrix4::identity();
        tr.fixed_view_mut::<3, 4>(0, 0).copy_from(cam_from_velo);
        let rect_from_velo = r0 * tr;
        let velo_from_rect = rect_from_velo.try_inverse().ok_or(SingularCalibration)?;
        let finite = |m: &Matrix4<f64>| m.iter().all(|v| v.is_finite());
        if !finite(&rect_from_velo) || !finite(&velo_from_rect) {
            return Err(SingularCalibration);
        }
        Ok(Self { rect_from_velo, velo_from_rect, image_from_rect: *p2 })
    }

    /// A LiDAR point in the rectified camera frame.
    #[must_use]
    pub fn rect_from_velo_point(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from_homogeneous(self.rect_from_velo * p.to_homogeneous()).unwrap_or(*p)
    }

    /// A rectified-camera point in the LiDAR frame.
    #[must_use]
    pub fn velo_from_rect_point(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from_homogeneous(self.velo_from_rect * p.to_homogeneous()).unwrap_or(*p)
    }

    /// Projects a rectified-camera point to pixels; `None` behind the camera (depth <= 1e-6).
    #[must_use]
    pub fn image_from_rect_point(&self, p: &Point3<f64>) -> Option<Point2<f64>> {
        let h = self.image_from_rect * p.to_homogeneous();
        (h.z > 1e-6).then(|| Point2::new(h.x / h.z, h.y / h.z))
    }

    /// The KITTI label box in the LiDAR frame.
    ///
    /// Follows the convention every KITTI tool uses (devkit, second.pytorch, OpenPCDet `gt_boxes_lidar`):
    /// the bottom centre is transformed, the centre is then raised by `h/2` along LiDAR +z, and
    /// `yaw = -(rotation_y + pi/2)`. The boxes are gravity-aligned in both frames, which is what the
    /// labels mean; the small tilt between the two frames is not applied to the yaw.
    #[must_use]
    pub fn velo_from_camera_box(&self, b: &CameraBox) -> Box3 {
        let bottom = self.velo_from_rect_point(&b.location);
        let (h, w, l) = (b.dims_hwl.x, b.dims_hwl.y, b.dims_hwl.z);
        Box3 {
            center: Point3::new(bottom.x, bottom.y, bottom.z + 0.5 * h),
            size: Vector3::new(l, w, h),
            yaw: wrap_angle(-(b.rotation_y + std::f64::consts::FRAC_PI_2)),
        }
    }

    /// The inverse of [`Self::velo_from_camera_box`].
    #[must_use]
    pub fn camera_from_velo_box(&self, b: &Box3) -> CameraBox {
        let bottom = Point3::new(b.center.x, b.center.y, b.center.z - 0.5 * b.size.z);
        CameraBox {
            location: self.rect_from_velo_point(&bottom),
            dims_hwl: Vector3::new(b.size.z, b.size.y, b.size.x),
            rotation_y: wrap_angle(-b.yaw - std::f64::consts::FRAC_PI_2),
        }
    }

    /// The 2D image box `[x1, y1, x2, y2]` of a LiDAR box: its corners projected with P2, then clipped to the
    /// image `(width, height)`. `None` when any corner is behind the camera or the clipped box is empty.
    #[must_use]
    pub fn image_box(&self, b: &Box3, image_size: (f64, f64)) -> Option<[f64; 4]> {
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for c in b.corners() {
            let px = self.image_from_rect_point(&self.rect_from_velo_point(&c))?;
            lo = [lo[0].min(px.x), lo[1].min(px.y)];
            hi = [hi[0].max(px.x), hi[1].max(px.y)];
        }
        let clipped = [
            lo[0].clamp(0.0, image_size.0 - 1.0),
            lo[1].clamp(0.0, image_size.1 - 1.0),
            hi[0].clamp(0.0, image_size.0 - 1.0),
            hi[1].clamp(0.0, image_size.1 - 1.0),
        ];
        (clipped[2] > clipped[0] && clipped[3] > clipped[1]).then_some(clipped)
    }
}

/// KITTI's observation angle `alpha` of a camera box: `rotation_y` minus the azimuth of its bottom centre seen
/// from the camera, `alpha = rotation_y - atan2(x, z)`, wrapped to `[-pi, pi)`.
#[must_use]
pub fn observation_angle(b: &CameraBox) -> f64 {
    wrap_angle(b.rotation_y - b.location.x.atan2(b.location.z))
}
