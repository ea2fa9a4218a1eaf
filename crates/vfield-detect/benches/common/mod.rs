//! What the vfield-detect benches (and vfield-core's learning-step bench) share: the allocator set-up of the `vfield`
//! binary (mimalloc as the global allocator, freed memory kept: big tensors are reused, not page-faulted afresh)
//! and the synthetic KITTI-like bench frame.
#![allow(dead_code)]

use vfield_detect::{Config, Sample};
use vfield_geom::Box3;
use vfield_geom::rng::SplitMix64;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// As `vfield` does at startup (`keep_freed_memory` in crates/vfield-cli/src/main.rs): mimalloc never purges freed
/// memory (option 15, `mi_option_purge_delay`, set to -1) unless `MIMALLOC_PURGE_DELAY` is set.
#[allow(unsafe_code)]
pub fn keep_freed_memory() {
    if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none() {
        // SAFETY: stores an option value; runs before the benchmark creates a device or any thread.
        unsafe { libmimalloc_sys::mi_option_set(15, -1) }
    }
}

/// About 20k points like a KITTI frame cropped to the camera view: ground, walls and a dozen cars.
pub fn frame(cfg: &Config, seed: u64) -> Sample {
    let r = cfg.model.voxel.range_m;
    let mut rng = SplitMix64::new(seed);
    let mut points = Vec::new();
    for _ in 0..14000 {
        let x = rng.uniform(f64::from(r[0]), f64::from(r[3]));
        let y = rng.uniform(f64::from(r[1]), f64::from(r[4])) * (x / f64::from(r[3])).min(1.0);
        points.push([x as f32, y as f32, (-1.73 + 0.02 * rng.normal()) as f32, 0.2]);
    }
    let mut boxes = Vec::new();
    for k in 0..12 {
        let x = f64::from(r[0]) + 5.0 + (f64::from(r[3]) - f64::from(r[0]) - 10.0) * (k as f64 + 0.5) / 12.0;
        let y = rng.uniform(f64::from(r[1]) * 0.5, f64::from(r[4]) * 0.5);
        let b = Box3::new([x, y, -0.95], [3.9, 1.6, 1.56], rng.uniform(-3.1, 3.1));
        for _ in 0..500 {
            let q = nalgebra::Point3::new(rng.uniform(-1.95, 1.95), rng.uniform(-0.8, 0.8), rng.uniform(-0.78, 0.78));
            let p = b.velo_from_local(&q);
            points.push([p.x as f32, p.y as f32, p.z as f32, 0.5]);
        }
        boxes.push(b);
    }
    Sample { id: "bench".into(), points, classes: vec![0; boxes.len()], boxes }
}
