//! Fixtures the unit tests of several modules share.

use nalgebra::Point3;

use crate::box3::Box3;
use crate::rng::SplitMix64;

/// 200 points spread through a car's box (10 m ahead, yaw 0.3) and one point far away, the last.
pub(crate) fn object_points() -> (Box3, Vec<[f32; 4]>) {
    let b = Box3::new([10.0, 2.0, -0.9], [4.0, 1.6, 1.5], 0.3);
    let mut rng = SplitMix64::new(3);
    let mut pts: Vec<[f32; 4]> = (0..200)
        .map(|_| {
            let q = Point3::new(rng.uniform(-1.9, 1.9), rng.uniform(-0.7, 0.7), rng.uniform(-0.7, 0.7));
            let p = b.velo_from_local(&q);
            [p.x as f32, p.y as f32, p.z as f32, rng.next_f64() as f32]
        })
        .collect();
    pts.push([30.0, 0.0, 0.0, 1.0]);
    (b, pts)
}
