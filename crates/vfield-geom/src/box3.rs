//! `Box3`: an oriented 3D box in the LiDAR frame (x forward, y left, z up, metres, radians).
//! Owns the box-local frame, corners and containment; camera-frame boxes are the IO crate's business
//! (`crashd_io::CameraBox`), so nothing here knows a dataset's conventions.

use nalgebra::{Matrix3, Point2, Point3, Vector3};

/// An upright oriented box in the LiDAR frame.
///
/// `center` is the geometric centre, `size` is `(l, w, h)` along the box's own x (heading), y (left) and z (up) axes,
/// and `yaw` is the rotation about +z; `yaw = 0` heads along +x, positive is counter-clockwise seen from above.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Box3 {
    /// Geometric centre, metres.
    pub center: Point3<f64>,
    /// `(l, w, h)`, metres.
    pub size: Vector3<f64>,
    /// Heading about +z, radians.
    pub yaw: f64,
}

/// Wraps an angle to `[-pi, pi)`.
#[must_use]
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut r = (a + std::f64::consts::PI).rem_euclid(two_pi) - std::f64::consts::PI;
    // rem_euclid may return exactly two_pi for tiny negative inputs after rounding.
    if r >= std::f64::consts::PI {
        r -= two_pi;
    }
    r
}

impl Box3 {
    /// A box from centre `(x, y, z)`, size `(l, w, h)` and yaw.
    #[must_use]
    pub fn new(center: [f64; 3], size: [f64; 3], yaw: f64) -> Self {
        Self { center: Point3::from(center), size: Vector3::from(size), yaw }
    }

    /// The OpenPCDet `gt_boxes_lidar` layout `[x, y, z, l, w, h, yaw]`.
    #[must_use]
    pub fn from_array(a: [f64; 7]) -> Self {
        Self::new([a[0], a[1], a[2]], [a[3], a[4], a[5]], a[6])
    }

    /// `[x, y, z, l, w, h, yaw]`.
    #[must_use]
    pub fn to_array(&self) -> [f64; 7] {
        [self.center.x, self.center.y, self.center.z, self.size.x, self.size.y, self.size.z, self.yaw]
    }

    /// Length (along the heading).
    #[must_use]
    pub fn l(&self) -> f64 {
        self.size.x
    }
    /// Width.
    #[must_use]
    pub fn w(&self) -> f64 {
        self.size.y
    }
    /// Height.
    #[must_use]
    pub fn h(&self) -> f64 {
        self.size.z
    }

    /// Volume in cubic metres.
    #[must_use]
    pub fn volume(&self) -> f64 {
        self.size.x * self.size.y * self.size.z
    }

    /// z of the bottom face.
    #[must_use]
    pub fn bottom_z(&self) -> f64 {
        self.center.z - 0.5 * self.size.z
    }

    /// z of the top face.
    #[must_use]
    pub fn top_z(&self) -> f64 {
        self.center.z + 0.5 * self.size.z
    }

    /// Rotation `velo_from_local` (about +z by `yaw`).
    #[must_use]
    pub fn rotation(&self) -> Matrix3<f64> {
        let (s, c) = self.yaw.sin_cos();
        Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
    }

    /// A point in the LiDAR frame expressed in the box-local frame (origin at the centre, x along the heading).
    #[must_use]
    pub fn local_from_velo(&self, p: &Point3<f64>) -> Point3<f64> {
        let (s, c) = self.yaw.sin_cos();
        let d = p - self.center;
        Point3::new(c * d.x + s * d.y, -s * d.x + c * d.y, d.z)
    }

    /// A box-local point in the LiDAR frame.
    #[must_use]
    pub fn velo_from_local(&self, q: &Point3<f64>) -> Point3<f64> {
        let (s, c) = self.yaw.sin_cos();
        Point3::new(self.center.x + c * q.x - s * q.y, self.center.y + s * q.x + c * q.y, self.center.z + q.z)
    }

    /// Whether `p` lies inside the box grown by `margin` metres on every side (boundary included).
    #[must_use]
    pub fn contains(&self, p: &Point3<f64>, margin: f64) -> bool {
        let q = self.local_from_velo(p);
        q.x.abs() <= 0.5 * self.size.x + margin
            && q.y.abs() <= 0.5 * self.size.y + margin
            && q.z.abs() <= 0.5 * self.size.z + margin
    }

    /// The eight corners, in the CrashD order: front_bottom_left, front_bottom_right, front_top_left,
    /// front_top_right, rear_bottom_left, rear_bottom_right, rear_top_left, rear_top_right
    /// (front = +x local, left = +y local, top = +z).
    #[must_use]
    pub fn corners(&self) -> [Point3<f64>; 8] {
        let (hl, hw, hh) = (0.5 * self.size.x, 0.5 * self.size.y, 0.5 * self.size.z);
        let local = [
            [hl, hw, -hh],
            [hl, -hw, -hh],
            [hl, hw, hh],
            [hl, -hw, hh],
            [-hl, hw, -hh],
            [-hl, -hw, -hh],
            [-hl, hw, hh],
            [-hl, -hw, hh],
        ];
        local.map(|q| self.velo_from_local(&Point3::from(q)))
    }

    /// The bird's-eye-view footprint, counter-clockwise seen from above (front-left, rear-left, rear-right,
    /// front-right).
    #[must_use]
    pub fn bev_corners(&self) -> [Point2<f64>; 4] {
        let (s, c) = self.yaw.sin_cos();
        let (hl, hw) = (0.5 * self.size.x, 0.5 * self.size.y);
        [[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]]
            .map(|[x, y]| Point2::new(self.center.x + c * x - s * y, self.center.y + s * x + c * y))
    }

    /// Azimuth of the ray from the sensor origin to the box centre, radians in `[-pi, pi)`.
    #[must_use]
    pub fn azimuth(&self) -> f64 {
        wrap_angle(self.center.y.atan2(self.center.x))
    }

    /// Horizontal distance from the sensor origin to the centre.
    #[must_use]
    pub fn bev_distance(&self) -> f64 {
        self.center.x.hypot(self.center.y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[track_caller]
    fn close(a: f64, b: f64, eps: f64) {
        assert!((a - b).abs() <= eps, "{a} vs {b}");
    }

    #[test]
    fn wrap_angle_range() {
        for a in [-10.0, -std::f64::consts::PI, 0.0, std::f64::consts::PI, 7.0, -1e-18] {
            let w = wrap_angle(a);
            assert!((-std::f64::consts::PI..std::f64::consts::PI).contains(&w), "{a} -> {w}");
            close((w - a).sin(), 0.0, 1e-12);
            close((w - a).cos(), 1.0, 1e-12);
        }
    }

    #[test]
    fn local_round_trip_and_corners() {
        let b = Box3::new([10.0, -3.0, -0.8], [4.0, 2.0, 1.5], 0.7);
        let p = Point3::new(11.0, -2.5, -0.2);
        let q = b.local_from_velo(&p);
        let back = b.velo_from_local(&q);
        close((back - p).norm(), 0.0, 1e-12);
        let c = b.corners();
        // front_bottom_left is at +l/2, +w/2, -h/2 locally
        let fbl = b.local_from_velo(&c[0]);
        close(fbl.x, 2.0, 1e-12);
        close(fbl.y, 1.0, 1e-12);
        close(fbl.z, -0.75, 1e-12);
        for corner in c {
            assert!(b.contains(&corner, 1e-9));
        }
        assert!(!b.contains(&Point3::new(10.0, -3.0, 1.0), 0.0));
    }

    #[test]
    fn bev_corners_are_ccw() {
        let b = Box3::new([1.0, 2.0, 0.0], [4.0, 2.0, 1.5], -2.0);
        let c = b.bev_corners();
        let mut area2 = 0.0;
        for i in 0..4 {
            let (p, q) = (c[i], c[(i + 1) % 4]);
            area2 += p.x * q.y - q.x * p.y;
        }
        close(area2 / 2.0, 8.0, 1e-9);
    }
}
