//! Anchors on the feature map (OpenPCDet's `AnchorGenerator` with `align_center = False`): centres spread from the
//! range's lower corner to its upper corner, ordered `(y, x, class, size, rotation)` exactly like the head's output.

use crate::config::ModelConfig;

/// An anchor `[x, y, z, l, w, h, yaw]` (centre z).
pub type AnchorBox = [f32; 7];

/// Every anchor of a model, with the layout needed to find the ones near a point quickly.
#[derive(Debug, Clone, PartialEq)]
pub struct AnchorGrid {
    /// Feature-map cells along x.
    pub fx: usize,
    /// Feature-map cells along y.
    pub fy: usize,
    /// Anchors per cell.
    pub per_location: usize,
    /// x of column 0 and the step between columns, metres.
    pub x0_step: [f32; 2],
    /// y of row 0 and the step between rows, metres.
    pub y0_step: [f32; 2],
    /// All anchors, index `((iy * fx) + ix) * per_location + a`.
    pub boxes: Vec<AnchorBox>,
    /// Class index of each anchor slot `a` within a cell.
    pub slot_class: Vec<usize>,
    /// Largest BEV half-diagonal of any anchor, metres (bounds the search for overlapping anchors).
    pub max_half_diag_m: f32,
}

impl AnchorGrid {
    /// The anchors of a model configuration.
    #[must_use]
    pub fn new(cfg: &ModelConfig) -> Self {
        let (fx, fy, _) = cfg.feature_map_size();
        let r = cfg.voxel.range_m;
        let step = |lo: f32, hi: f32, n: usize| if n > 1 { (hi - lo) / (n as f32 - 1.0) } else { 0.0 };
        let x0_step = [r[0], step(r[0], r[3], fx)];
        let y0_step = [r[1], step(r[1], r[4], fy)];
        let mut slots: Vec<(usize, [f32; 3], f32, f32)> = Vec::new();
        for (c, a) in cfg.head.anchors.iter().enumerate() {
            for s in &a.sizes_m {
                for &yaw in &a.rotations_rad {
                    slots.push((c, *s, yaw, a.bottom_z_m + 0.5 * s[2]));
                }
            }
        }
        let per_location = slots.len();
        let mut boxes = Vec::with_capacity(fx * fy * per_location);
        for iy in 0..fy {
            let y = y0_step[0] + iy as f32 * y0_step[1];
            for ix in 0..fx {
                let x = x0_step[0] + ix as f32 * x0_step[1];
                for (_, s, yaw, z) in &slots {
                    boxes.push([x, y, *z, s[0], s[1], s[2], *yaw]);
                }
            }
        }
        let max_half_diag_m = slots.iter().map(|(_, s, _, _)| 0.5 * s[0].hypot(s[1])).fold(0.0, f32::max);
        Self {
            fx,
            fy,
            per_location,
            x0_step,
            y0_step,
            boxes,
            slot_class: slots.iter().map(|s| s.0).collect(),
            max_half_diag_m,
        }
    }

    /// Number of anchors.
    #[must_use]
    pub fn len(&self) -> usize {
        self.boxes.len()
    }

    /// Whether there are none.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.boxes.is_empty()
    }

    /// Class index of anchor `i`.
    #[must_use]
    pub fn class_of(&self, i: usize) -> usize {
        self.slot_class.get(i % self.per_location.max(1)).copied().unwrap_or(0)
    }

    /// Indices of the anchors whose centre lies within `radius_m` of `(x, y)` along both axes (a superset of the
    /// anchors whose footprint can overlap a box of half-diagonal `radius_m - max_half_diag_m` centred there).
    pub fn near(&self, x: f32, y: f32, radius_m: f32) -> impl Iterator<Item = usize> + '_ {
        let range = |c: f32, [c0, step]: [f32; 2], n: usize| -> (usize, usize) {
            if n == 0 {
                return (0, 0);
            }
            if step <= 0.0 {
                return (0, n);
            }
            let lo = ((c - radius_m - c0) / step).ceil().max(0.0);
            let hi = ((c + radius_m - c0) / step).floor() + 1.0;
            let hi = hi.clamp(0.0, n as f32);
            (lo.min(hi) as usize, hi as usize)
        };
        let (x_lo, x_hi) = range(x, self.x0_step, self.fx);
        let (y_lo, y_hi) = range(y, self.y0_step, self.fy);
        let (fx, per) = (self.fx, self.per_location);
        (y_lo..y_hi).flat_map(move |iy| {
            (x_lo..x_hi).flat_map(move |ix| {
                let base = (iy * fx + ix) * per;
                base..base + per
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kitti_anchor_layout() {
        let cfg = ModelConfig::default();
        let g = AnchorGrid::new(&cfg);
        assert_eq!((g.fx, g.fy, g.per_location), (216, 248, 2));
        assert_eq!(g.len(), 216 * 248 * 2);
        // Corners of the range, both yaws; centre z = bottom -1.78 + 1.56 / 2.
        let first = g.boxes[0];
        assert_eq!(first[..2], [0.0, -39.68]);
        assert!((first[2] - (-1.0)).abs() < 1e-6);
        assert_eq!(first[3..6], [3.9, 1.6, 1.56]);
        assert_eq!(first[6], 0.0);
        assert!((g.boxes[1][6] - std::f32::consts::FRAC_PI_2).abs() < 1e-6);
        let last = g.boxes[g.len() - 1];
        assert!((last[0] - 69.12).abs() < 1e-3 && (last[1] - 39.68).abs() < 1e-3);
        // Row-major (y, x, slot): anchor 2 is the next x.
        assert!(g.boxes[2][0] > 0.0 && g.boxes[2][1] == -39.68);
        assert!(g.boxes[2 * 216][1] > -39.68);
        assert_eq!(g.class_of(3), 0);
    }

    #[test]
    fn near_is_a_superset_of_the_close_anchors() {
        let g = AnchorGrid::new(&ModelConfig::default());
        let (x, y, r) = (20.3f32, -3.1f32, 2.5f32);
        let near: std::collections::HashSet<usize> = g.near(x, y, r).collect();
        for (i, b) in g.boxes.iter().enumerate() {
            let inside = (b[0] - x).abs() <= r - 1e-3 && (b[1] - y).abs() <= r - 1e-3;
            if inside {
                assert!(near.contains(&i), "anchor {i} at {b:?} missing");
            }
        }
        assert!(near.len() < 1000);
        assert_eq!(g.near(-100.0, 0.0, 1.0).count(), 0);
    }
}
