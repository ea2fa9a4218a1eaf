//! World transforms of a whole sample (OpenPCDet's `random_world_flip / rotation / scaling`) and the range filter.
//! Points and boxes move together, so every point stays in its box.

use crate::data::Sample;
use crate::model::voxel::PillarGrid;

/// Mirror about the x axis (`y -> -y`), or about the y axis (`x -> -x`) when `about_y`.
pub fn flip(s: &mut Sample, about_y: bool) {
    for p in &mut s.points {
        if about_y {
            p[0] = -p[0];
        } else {
            p[1] = -p[1];
        }
    }
    for b in &mut s.boxes {
        if about_y {
            b.center.x = -b.center.x;
            b.yaw = vfield_geom::wrap_angle(std::f64::consts::PI - b.yaw);
        } else {
            b.center.y = -b.center.y;
            b.yaw = vfield_geom::wrap_angle(-b.yaw);
        }
    }
}

/// Rotate about +z by `t` radians.
pub fn rotate(s: &mut Sample, t: f64) {
    let (sn, cs) = t.sin_cos();
    let (sf, cf) = (sn as f32, cs as f32);
    for p in &mut s.points {
        let (x, y) = (p[0], p[1]);
        p[0] = cf * x - sf * y;
        p[1] = sf * x + cf * y;
    }
    for b in &mut s.boxes {
        let (x, y) = (b.center.x, b.center.y);
        b.center.x = cs * x - sn * y;
        b.center.y = sn * x + cs * y;
        b.yaw = vfield_geom::wrap_angle(b.yaw + t);
    }
}

/// Scale about the origin by `k`.
pub fn scale(s: &mut Sample, k: f64) {
    let kf = k as f32;
    for p in &mut s.points {
        p[0] *= kf;
        p[1] *= kf;
        p[2] *= kf;
    }
    for b in &mut s.boxes {
        b.center.coords *= k;
        b.size *= k;
    }
}

/// Keep the points inside the voxel range and the boxes with at least one BEV corner inside it
/// (OpenPCDet `mask_boxes_outside_range_numpy`, `min_num_corners = 1`).
pub fn range_filter(s: &mut Sample, grid: &PillarGrid) {
    s.points.retain(|p| grid.cell([p[0], p[1], p[2]]).is_some());
    let r = grid.range_m;
    let keep: Vec<bool> = s
        .boxes
        .iter()
        .map(|b| {
            b.bev_corners()
                .iter()
                .any(|c| c.x >= r[0] as f64 && c.x <= r[3] as f64 && c.y >= r[1] as f64 && c.y <= r[4] as f64)
        })
        .collect();
    let mut k = keep.iter();
    s.boxes.retain(|_| k.next().copied().unwrap_or(false));
    let mut k = keep.iter();
    s.classes.retain(|_| k.next().copied().unwrap_or(false));
}
