//! The simulated camera: KITTI's calibration of the 2011-09-26 drives (P2, R0_rect, Tr_velo_to_cam,
//! Tr_imu_to_velo, as in training frame 000000) and the 1242 x 375 image the 2D boxes are clipped to.

use crashd_io::CameraRig;
use nalgebra::{Matrix3, Matrix3x4};

/// Image size `(width, height)` in pixels.
pub const IMAGE_SIZE: (u32, u32) = (1242, 375);

/// The KITTI calibration matrices, named by what they map (`a_from_b`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KittiCalib {
    /// `P0`..`P3`: rectified camera frame -> pixels of cameras 0-3.
    pub p: [Matrix3x4<f64>; 4],
    /// `R0_rect`.
    pub rect_from_cam: Matrix3<f64>,
    /// `Tr_velo_to_cam`.
    pub cam_from_velo: Matrix3x4<f64>,
    /// `Tr_imu_to_velo`.
    pub velo_from_imu: Matrix3x4<f64>,
}

#[rustfmt::skip]
const P: [[f64; 12]; 4] = [
    [7.070493e2, 0.0, 6.040814e2, 0.0, 0.0, 7.070493e2, 1.805066e2, 0.0, 0.0, 0.0, 1.0, 0.0],
    [7.070493e2, 0.0, 6.040814e2, -3.797842e2, 0.0, 7.070493e2, 1.805066e2, 0.0, 0.0, 0.0, 1.0, 0.0],
    [7.070493e2, 0.0, 6.040814e2, 4.575831e1, 0.0, 7.070493e2, 1.805066e2, -3.454157e-1, 0.0, 0.0, 1.0, 4.981016e-3],
    [7.070493e2, 0.0, 6.040814e2, -3.341081e2, 0.0, 7.070493e2, 1.805066e2, 2.330660, 0.0, 0.0, 1.0, 3.201153e-3],
];
#[rustfmt::skip]
const R0: [f64; 9] = [
    9.999128e-1, 1.009263e-2, -8.511932e-3,
    -1.012729e-2, 9.999406e-1, -4.037671e-3,
    8.470675e-3, 4.123522e-3, 9.999556e-1,
];
#[rustfmt::skip]
const TR_VELO: [f64; 12] = [
    6.927964e-3, -9.999722e-1, -2.757829e-3, -2.457729e-2,
    -1.162982e-3, 2.749836e-3, -9.999955e-1, -6.127237e-2,
    9.999753e-1, 6.931141e-3, -1.143899e-3, -3.321029e-1,
];
#[rustfmt::skip]
const TR_IMU: [f64; 12] = [
    9.999976e-1, 7.553071e-4, -2.035826e-3, -8.086759e-1,
    -7.854027e-4, 9.998898e-1, -1.482298e-2, 3.195559e-1,
    2.024406e-3, 1.482454e-2, 9.998881e-1, -7.997231e-1,
];

impl KittiCalib {
    /// The calibration every simulated frame uses.
    #[must_use]
    pub fn kitti() -> Self {
        Self {
            p: P.map(|r| Matrix3x4::from_row_slice(&r)),
            rect_from_cam: Matrix3::from_row_slice(&R0),
            cam_from_velo: Matrix3x4::from_row_slice(&TR_VELO),
            velo_from_imu: Matrix3x4::from_row_slice(&TR_IMU),
        }
    }

    /// The LiDAR <-> camera rig; `None` only if the constants were singular (they are not).
    #[must_use]
    pub fn rig(&self) -> Option<CameraRig> {
        CameraRig::new(&self.rect_from_cam, &self.cam_from_velo, &self.p[2]).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    #[test]
    fn a_point_ahead_projects_near_the_principal_point() {
        let rig = KittiCalib::kitti().rig().unwrap();
        let p = rig.rect_from_velo_point(&Point3::new(20.0, 0.0, -0.08));
        let px = rig.image_from_rect_point(&p).unwrap();
        assert!((px.x - 621.0).abs() < 30.0 && (px.y - 187.0).abs() < 30.0, "{px:?}");
        assert!(p.z > 19.0);
    }
}
