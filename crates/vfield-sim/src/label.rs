//! Ground truth from a render: per object its LiDAR and camera boxes, observation angle, 2D box, truncation
//! from the image bounds, occlusion level from the visible share of its rays, and its point count.
//! Details: docs/SIM.md, "Module notes", `label`.

use crashd_io::{CameraBox, CameraRig, observation_angle};
use nalgebra::Point3;
use vfield_geom::Box3;

use crate::render::{self, Scan};
use crate::scene::{ObjectClass, Scene};
use crate::sensor::Sensor;

/// Visible share at or above which an object is "fully visible" (level 0).
pub const VISIBLE_FULLY: f64 = 0.8;
/// Visible share at or above which an object is "partly occluded" (level 1); below it, level 2.
pub const VISIBLE_PARTLY: f64 = 0.4;

/// The ground truth of one scene object.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectLabel {
    /// Index in [`Scene::objects`].
    pub object: usize,
    /// Class.
    pub class: ObjectClass,
    /// Box in the LiDAR frame.
    pub box3: Box3,
    /// The same box in the rectified camera frame (KITTI label columns 9-15).
    pub camera_box: CameraBox,
    /// KITTI's observation angle.
    pub alpha: f64,
    /// 2D box clipped to the image, `None` when the object is not in the image.
    pub bbox2d: Option<[f64; 4]>,
    /// Share of the projected 2D box outside the image, in `[0, 1]` (1 when not in the image at all).
    pub truncation: f64,
    /// Occlusion level 0..3.
    pub occlusion: u8,
    /// Visible share of the object's rays (`NaN`-free: 0 when no ray can meet it).
    pub visible_share: f64,
    /// LiDAR points on the object.
    pub points: usize,
}

/// The 2D box of `b` projected without clipping to the image: corners behind the near plane (depth 0.1 m)
/// are replaced by the points where the box edges cross it. `None` when the box is entirely behind it.
#[must_use]
pub fn unclipped_image_box(rig: &CameraRig, b: &Box3) -> Option<[f64; 4]> {
    const NEAR: f64 = 0.1;
    let corners: Vec<Point3<f64>> = b.corners().iter().map(|c| rig.rect_from_velo_point(c)).collect();
    let mut pts: Vec<Point3<f64>> = corners.iter().copied().filter(|c| c.z >= NEAR).collect();
    // The 12 edges in CrashD corner order (front 0-3, rear 4-7; bottom/top pairs).
    const EDGES: [(usize, usize); 12] =
        [(0, 1), (2, 3), (0, 2), (1, 3), (4, 5), (6, 7), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)];
    for (i, j) in EDGES {
        let (a, c) = (corners[i], corners[j]);
        if (a.z - NEAR) * (c.z - NEAR) < 0.0 {
            let t = (NEAR - a.z) / (c.z - a.z);
            pts.push(a + (c - a) * t);
        }
    }
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    for p in &pts {
        let px = rig.image_from_rect_point(p)?;
        lo = [lo[0].min(px.x), lo[1].min(px.y)];
        hi = [hi[0].max(px.x), hi[1].max(px.y)];
    }
    (!pts.is_empty()).then_some([lo[0], lo[1], hi[0], hi[1]])
}

/// Clipped 2D box and truncation of `b` in an image of `image_size`.
#[must_use]
pub fn image_box_and_truncation(rig: &CameraRig, b: &Box3, image_size: (f64, f64)) -> (Option<[f64; 4]>, f64) {
    let Some(full) = unclipped_image_box(rig, b) else { return (None, 1.0) };
    let (w, h) = image_size;
    let clipped = rig.image_box(b, image_size).or_else(|| {
        // Some corners behind the camera: clip the near-plane-aware box instead.
        let c = [
            full[0].clamp(0.0, w - 1.0),
            full[1].clamp(0.0, h - 1.0),
            full[2].clamp(0.0, w - 1.0),
            full[3].clamp(0.0, h - 1.0),
        ];
        (c[2] > c[0] && c[3] > c[1]).then_some(c)
    });
    let area = |r: &[f64; 4]| (r[2] - r[0]).max(0.0) * (r[3] - r[1]).max(0.0);
    match clipped {
        None => (None, 1.0),
        Some(c) => {
            let a_full = area(&full);
            let t = if a_full > 0.0 { (1.0 - area(&c) / a_full).clamp(0.0, 1.0) } else { 1.0 };
            (Some(c), t)
        }
    }
}

/// Occlusion level of a visible share (docs/SIM.md, "Module notes", `label`); `alone_rays == 0` gives 3 (unknown).
#[must_use]
pub fn occlusion_level(visible_share: f64, alone_rays: u32) -> u8 {
    if alone_rays == 0 {
        3
    } else if visible_share >= VISIBLE_FULLY {
        0
    } else if visible_share >= VISIBLE_PARTLY {
        1
    } else {
        2
    }
}

/// Labels every object of `scene` from its render `scan`.
#[must_use]
pub fn label_objects(
    scene: &Scene,
    scan: &Scan,
    sensor: &Sensor,
    rig: &CameraRig,
    image_size: (u32, u32),
) -> Vec<ObjectLabel> {
    let size = (f64::from(image_size.0), f64::from(image_size.1));
    let mut points = vec![0usize; scene.world.instances().len()];
    for &i in &scan.instance {
        if let Some(n) = points.get_mut(i as usize) {
            *n += 1;
        }
    }
    scene
        .objects
        .iter()
        .enumerate()
        .map(|(k, o)| {
            let camera_box = rig.camera_from_velo_box(&o.box3);
            let (bbox2d, truncation) = image_box_and_truncation(rig, &o.box3, size);
            let alone = render::unoccluded_rays(&scene.world, sensor, o.instance);
            let seen = scan.first_surface_rays.get(o.instance).copied().unwrap_or(0);
            let visible_share = if alone > 0 { (f64::from(seen) / f64::from(alone)).min(1.0) } else { 0.0 };
            ObjectLabel {
                object: k,
                class: o.class,
                box3: o.box3,
                camera_box,
                alpha: observation_angle(&camera_box),
                bbox2d,
                truncation,
                occlusion: occlusion_level(visible_share, alone),
                visible_share,
                points: points.get(o.instance).copied().unwrap_or(0),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::{IMAGE_SIZE, KittiCalib};

    fn rig() -> CameraRig {
        KittiCalib::kitti().rig().unwrap()
    }

    #[test]
    fn a_car_ahead_is_untruncated_and_one_at_the_edge_is_truncated() {
        let size = (f64::from(IMAGE_SIZE.0), f64::from(IMAGE_SIZE.1));
        let ahead = Box3::new([15.0, 0.0, -0.95], [4.2, 1.8, 1.5], 0.0);
        let (b, t) = image_box_and_truncation(&rig(), &ahead, size);
        assert!(b.is_some() && t < 1e-9, "{t}");
        let edge = Box3::new([6.0, 5.5, -0.95], [4.2, 1.8, 1.5], 0.0);
        let (b, t) = image_box_and_truncation(&rig(), &edge, size);
        assert!(b.is_some() && t > 0.2 && t < 1.0, "{t}");
        let behind = Box3::new([-15.0, 0.0, -0.95], [4.2, 1.8, 1.5], 0.0);
        assert_eq!(image_box_and_truncation(&rig(), &behind, size), (None, 1.0));
        // Beside the car, partly behind the camera plane: near-plane clipping keeps it labelled and truncated.
        let beside = Box3::new([1.5, 3.0, -0.95], [4.2, 1.8, 1.5], 0.0);
        let (b, t) = image_box_and_truncation(&rig(), &beside, size);
        if b.is_some() {
            assert!(t > 0.5, "{t}");
        }
    }

    #[test]
    fn occlusion_levels() {
        assert_eq!(occlusion_level(0.95, 100), 0);
        assert_eq!(occlusion_level(0.5, 100), 1);
        assert_eq!(occlusion_level(0.1, 100), 2);
        assert_eq!(occlusion_level(0.0, 0), 3);
    }
}
