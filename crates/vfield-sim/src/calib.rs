//! The simulated cameras: KITTI's calibration of the 2011-09-26 drives (P2, R0_rect, Tr_velo_to_cam,
//! Tr_imu_to_velo, as in training frame 000000) and the 1242 x 375 image the 2D boxes are clipped to; and the
//! front camera of the Waymo KITTI-format conversion (1920 x 1280), whose `Tr_velo_to_cam` maps the Waymo
//! vehicle frame.

use crashd_io::CameraRig;
use nalgebra::{Matrix3, Matrix3x4};

/// Image size `(width, height)` in pixels.
pub const IMAGE_SIZE: (u32, u32) = (1242, 375);

/// Image size of Waymo's front camera `(width, height)`, pixels.
pub const WAYMO_IMAGE_SIZE: (u32, u32) = crashd_io::waymo::WAYMO_FRONT_IMAGE_SIZE;
/// Focal length of Waymo's front camera, pixels (typical of the v1 segments; each segment has its own).
pub const WAYMO_FOCAL_PX: f64 = 2055.6;
/// Principal point of Waymo's front camera, pixels (typical; each segment has its own).
pub const WAYMO_PRINCIPAL_POINT_PX: (f64, f64) = (939.7, 641.1);
/// Where Waymo's front camera sits in the vehicle frame, metres (typical: behind the windshield top, 1.5 m ahead
/// of the rear axle, 2.1 m high), looking straight ahead.
pub const WAYMO_CAMERA_IN_VEHICLE_M: [f64; 3] = [1.5, 0.0, 2.1];

/// The Waymo front camera as the KITTI-format conversion writes it: `P0` (the same matrix is used for `P0`-`P3`:
/// the other cameras are not simulated, and crashd-io projects with `P2`), `R0_rect = I`, and `Tr_velo_to_cam`
/// from the vehicle frame (x forward, y left, z up) to the camera frame (x right, y down, z forward).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WaymoCalib {
    /// The front camera's projection (rectified camera frame -> pixels).
    pub p: Matrix3x4<f64>,
    /// `Tr_velo_to_cam`: vehicle frame -> camera frame.
    pub cam_from_vehicle: Matrix3x4<f64>,
}

impl WaymoCalib {
    /// The calibration every Waymo-like frame uses.
    #[must_use]
    pub fn front() -> Self {
        let f = WAYMO_FOCAL_PX;
        let (cu, cv) = WAYMO_PRINCIPAL_POINT_PX;
        let [cx, cy, cz] = WAYMO_CAMERA_IN_VEHICLE_M;
        // camera x = -vehicle y, camera y = -vehicle z, camera z = vehicle x, about the camera's position.
        #[rustfmt::skip]
        let cam_from_vehicle = Matrix3x4::new(
            0.0, -1.0, 0.0, cy,
            0.0, 0.0, -1.0, cz,
            1.0, 0.0, 0.0, -cx,
        );
        Self { p: Matrix3x4::new(f, 0.0, cu, 0.0, 0.0, f, cv, 0.0, 0.0, 0.0, 1.0, 0.0), cam_from_vehicle }
    }

    /// `Tr_velo_to_cam` for points in a LiDAR frame whose origin is at `vehicle_from_lidar_m` in the vehicle
    /// frame (axes parallel): the rig a scene laid out in the sensor's frame is labelled with.
    #[must_use]
    pub fn cam_from_lidar(&self, vehicle_from_lidar_m: [f64; 3]) -> Matrix3x4<f64> {
        let mut m = self.cam_from_vehicle;
        for r in 0..3 {
            m[(r, 3)] += (0..3).map(|c| m[(r, c)] * vehicle_from_lidar_m[c]).sum::<f64>();
        }
        m
    }

    /// The LiDAR <-> camera rig for a LiDAR frame at `vehicle_from_lidar_m`; `None` only if the constants were
    /// singular (they are not).
    #[must_use]
    pub fn rig(&self, vehicle_from_lidar_m: [f64; 3]) -> Option<CameraRig> {
        CameraRig::new(&Matrix3::identity(), &self.cam_from_lidar(vehicle_from_lidar_m), &self.p).ok()
    }
}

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

    #[test]
    fn the_waymo_camera_looks_ahead_from_its_mount() {
        let c = WaymoCalib::front();
        let rig = c.rig([0.0; 3]).unwrap();
        // A point on the camera's axis 20 m ahead projects onto the principal point.
        let p = rig.rect_from_velo_point(&Point3::new(21.5, 0.0, 2.1));
        assert!((p.z - 20.0).abs() < 1e-12 && p.x.abs() < 1e-12 && p.y.abs() < 1e-12, "{p:?}");
        let px = rig.image_from_rect_point(&p).unwrap();
        assert!((px.x - 939.7).abs() < 1e-9 && (px.y - 641.1).abs() < 1e-9, "{px:?}");
        // The same point seen from a LiDAR frame 1.43 m ahead and 2.184 m up maps to the same camera point.
        let t = [1.43, 0.0, 2.184];
        let rig_l = c.rig(t).unwrap();
        let q = rig_l.rect_from_velo_point(&Point3::new(21.5 - t[0], 0.0, 2.1 - t[2]));
        assert!((q - p).norm() < 1e-12, "{q:?}");
        // The ground under the camera projects below the image centre.
        let g = rig.rect_from_velo_point(&Point3::new(20.0, 0.0, 0.0));
        assert!(rig.image_from_rect_point(&g).unwrap().y > 641.1 + 100.0);
    }
}
