//! Seeded synthetic KITTI-like evaluation sets for benches and tests: cars, vans, pedestrians and cyclists in the
//! camera frame with projected 2D boxes, difficulty fields, DontCare regions, and perturbed, scored predictions.
//! Same seed, same frames. Not a dataset: no points, only what the evaluator reads.

use crashd_io::CameraBox;
use nalgebra::{Point3, Vector3};
use vfield_geom::rng::SplitMix64;

use crate::object::{DONT_CARE, EvalFrame, EvalObject, eval_from_camera_box};

/// The KITTI left colour camera's typical projection (P2), pixels.
const P2: [[f64; 4]; 3] =
    [[721.5377, 0.0, 609.5593, 44.85728], [0.0, 721.5377, 172.854, 0.216_379_1], [0.0, 0.0, 1.0, 0.002_745_884]];
const IMG: (f64, f64) = (1242.0, 375.0);

/// Clipped 2D box of a camera box; `None` behind the camera or outside the image.
#[must_use]
pub fn project_camera_box(c: &CameraBox) -> Option<[f64; 4]> {
    let (h, w, l) = (c.dims_hwl.x, c.dims_hwl.y, c.dims_hwl.z);
    let (s, co) = c.rotation_y.sin_cos();
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for dx in [l / 2.0, -l / 2.0] {
        for dy in [0.0, -h] {
            for dz in [w / 2.0, -w / 2.0] {
                let p = [co * dx + s * dz + c.location.x, dy + c.location.y, -s * dx + co * dz + c.location.z, 1.0];
                let row = |r: usize| (0..4).map(|k| P2[r][k] * p[k]).sum::<f64>();
                let depth = row(2);
                if depth < 0.5 {
                    return None;
                }
                let (u, v) = (row(0) / depth, row(1) / depth);
                lo = [lo[0].min(u), lo[1].min(v)];
                hi = [hi[0].max(u), hi[1].max(v)];
            }
        }
    }
    let b = [lo[0].max(0.0), lo[1].max(0.0), hi[0].min(IMG.0 - 1.0), hi[1].min(IMG.1 - 1.0)];
    (b[2] - b[0] >= 2.0 && b[3] - b[1] >= 2.0).then_some(b)
}

fn object(class: &str, c: CameraBox, bbox: [f64; 4], truncation: f64, occlusion: i32, score: f64) -> EvalObject {
    EvalObject {
        class_name: class.to_string(),
        truncation,
        occlusion,
        alpha: vfield_geom::wrap_angle(c.rotation_y - c.location.x.atan2(c.location.z)),
        bbox2d: Some(bbox),
        box3: Some(eval_from_camera_box(&c)),
        score,
    }
}

/// Mean `(h, w, l)` per class.
fn dims(class: &str) -> (f64, f64, f64) {
    match class {
        "Van" => (2.2, 1.9, 5.1),
        "Pedestrian" => (1.76, 0.66, 0.84),
        "Cyclist" => (1.74, 0.6, 1.76),
        _ => (1.53, 1.63, 3.88),
    }
}

/// `frames` frames with about `gt_per_frame` ground-truth objects and `preds_per_frame` predictions each (the
/// KITTI val split: 3769 frames, about 4 objects and, for a typical detector output, about 50 predictions).
#[must_use]
pub fn kitti_like(frames: usize, gt_per_frame: usize, preds_per_frame: usize, seed: u64) -> Vec<EvalFrame> {
    let mut rng = SplitMix64::new(seed);
    let classes = ["Car", "Car", "Car", "Car", "Car", "Car", "Car", "Van", "Pedestrian", "Cyclist"];
    let det_classes = ["Car", "Car", "Car", "Car", "Car", "Car", "Pedestrian", "Cyclist"];
    (0..frames)
        .map(|fi| {
            let mut gt: Vec<EvalObject> = Vec::new();
            let n = rng.below(2 * gt_per_frame + 1);
            let mut tries = 0;
            while gt.len() < n && tries < 100 {
                tries += 1;
                let class = classes[rng.below(classes.len())];
                let (h, w, l) = dims(class);
                let z = rng.uniform(4.0, 70.0);
                let x = rng.uniform(-0.7, 0.7) * z;
                let c = CameraBox {
                    location: Point3::new(x, 1.65 + 0.1 * rng.normal(), z),
                    dims_hwl: Vector3::new(h * (1.0 + 0.05 * rng.normal()), w, l * (1.0 + 0.06 * rng.normal())),
                    rotation_y: rng.uniform(-std::f64::consts::PI, std::f64::consts::PI),
                };
                let clear = gt.iter().all(|o| {
                    o.box3.is_none_or(|b| (b.center.x - x).hypot(b.center.y - z) > 0.5 * (b.size.x + l) + 0.3)
                });
                let Some(bbox) = project_camera_box(&c).filter(|_| clear) else { continue };
                let truncation = if rng.next_f64() < 0.7 { 0.0 } else { rng.uniform(0.0, 0.8) };
                let occlusion = [0, 0, 0, 1, 1, 2, 3][rng.below(7)];
                gt.push(object(class, c, bbox, truncation, occlusion, 0.0));
            }
            let mut dt = Vec::with_capacity(preds_per_frame);
            for g in &gt {
                if rng.next_f64() > 0.85 {
                    continue;
                }
                let Some(b) = g.box3 else { continue };
                let cb = crate::object::camera_box_from_eval(&b);
                let noise = 0.06 + 0.004 * cb.location.z;
                let c = CameraBox {
                    location: Point3::new(
                        cb.location.x + noise * rng.normal(),
                        cb.location.y + 0.05 * rng.normal(),
                        cb.location.z + noise * rng.normal(),
                    ),
                    dims_hwl: cb.dims_hwl * (1.0 + 0.04 * rng.normal()),
                    rotation_y: cb.rotation_y + 0.05 * rng.normal(),
                };
                let Some(bbox) = project_camera_box(&c) else { continue };
                let class = if g.class_name == "Van" { "Car" } else { g.class_name.as_str() };
                dt.push(object(class, c, bbox, 0.0, 0, rng.uniform(0.3, 0.99)));
            }
            while dt.len() < preds_per_frame {
                let class = det_classes[rng.below(det_classes.len())];
                let (h, w, l) = dims(class);
                let z = rng.uniform(3.0, 75.0);
                let c = CameraBox {
                    location: Point3::new(rng.uniform(-0.8, 0.8) * z, 1.65 + 0.2 * rng.normal(), z),
                    dims_hwl: Vector3::new(h, w, l),
                    rotation_y: rng.uniform(-std::f64::consts::PI, std::f64::consts::PI),
                };
                let Some(bbox) = project_camera_box(&c) else { continue };
                let s = rng.next_f64();
                dt.push(object(class, c, bbox, 0.0, 0, 0.01 + 0.5 * s * s));
            }
            for _ in 0..rng.below(3) {
                let (u, v) = (rng.uniform(0.0, IMG.0 - 90.0), rng.uniform(120.0, IMG.1 - 40.0));
                gt.push(EvalObject {
                    class_name: DONT_CARE.to_string(),
                    truncation: -1.0,
                    occlusion: -1,
                    alpha: -10.0,
                    bbox2d: Some([u, v, u + rng.uniform(15.0, 90.0), v + rng.uniform(10.0, 40.0)]),
                    box3: None,
                    score: 0.0,
                });
            }
            EvalFrame { id: format!("{fi:06}"), gt, dt, groups: Vec::new() }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeded_and_sized() {
        let a = kitti_like(50, 4, 50, 1);
        assert_eq!(a, kitti_like(50, 4, 50, 1));
        assert_ne!(a, kitti_like(50, 4, 50, 2));
        let n_gt: usize = a.iter().map(|f| f.gt.iter().filter(|o| !o.is_dont_care()).count()).sum();
        assert!(n_gt > 100 && n_gt < 300, "{n_gt}");
        assert!(a.iter().all(|f| f.dt.len() >= 50));
    }
}
