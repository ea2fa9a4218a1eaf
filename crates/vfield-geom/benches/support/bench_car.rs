//! The car of the deform benchmark, shared by `benches/geom.rs` and `examples/deform_dump.rs` (the numpy
//! cross-check times the same input): `n` points uniform in a 3.9 x 1.6 x 1.56 m box 15 m ahead, yaw 0.4.

use nalgebra::Point3;
use vfield_geom::Box3;
use vfield_geom::rng::SplitMix64;

/// The box and its `n` points (all inside; 4th channel 0.3).
pub fn bench_car(n: usize, seed: u64) -> (Box3, Vec<[f32; 4]>) {
    let b = Box3::new([15.0, 3.0, -0.95], [3.9, 1.6, 1.56], 0.4);
    let mut rng = SplitMix64::new(seed);
    let pts = (0..n)
        .map(|_| {
            let q = Point3::new(rng.uniform(-1.95, 1.95), rng.uniform(-0.8, 0.8), rng.uniform(-0.78, 0.78));
            let p = b.velo_from_local(&q);
            [p.x as f32, p.y as f32, p.z as f32, 0.3]
        })
        .collect();
    (b, pts)
}
