//! Anchor target assignment by BEV IoU (OpenPCDet's `AxisAlignedTargetAssigner` rules, with the exact rotated
//! overlap of `vfield_geom::iou_bev`): positives, ignored anchors, background, regression and direction targets.

use vfield_geom::Box3;

use crate::config::AnchorClassConfig;
use crate::model::anchors::{AnchorBox, AnchorGrid};
use crate::post::coder::BoxCoder;

/// A ground-truth object as the detector sees it: `[x, y, z, l, w, h, yaw]` (centre z) and a class index.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GtBox {
    /// The box.
    pub boxes: AnchorBox,
    /// Index into the configured classes.
    pub class: usize,
}

impl GtBox {
    /// From a [`Box3`].
    #[must_use]
    pub fn from_box3(b: &Box3, class: usize) -> Self {
        let a = b.to_array();
        Self { boxes: a.map(|v| v as f32), class }
    }
}

/// The label of one anchor.
pub const IGNORE: i32 = -1;
/// Background.
pub const BACKGROUND: i32 = 0;

/// Targets of every anchor of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Targets {
    /// [`IGNORE`], [`BACKGROUND`] or `class + 1`.
    pub labels: Vec<i32>,
    /// Matched ground-truth index, `-1` when none.
    pub matched_gt: Vec<i32>,
    /// Residuals of positives (zeros elsewhere).
    pub reg: Vec<[f32; 7]>,
    /// Direction bin of positives (0 elsewhere).
    pub dir: Vec<u8>,
}

impl Targets {
    /// Indices of the positive anchors.
    #[must_use]
    pub fn positives(&self) -> Vec<usize> {
        self.labels.iter().enumerate().filter(|(_, l)| **l > 0).map(|(i, _)| i).collect()
    }
}

fn to_box3(b: &AnchorBox) -> Box3 {
    Box3::new([b[0] as f64, b[1] as f64, b[2] as f64], [b[3] as f64, b[4] as f64, b[5] as f64], b[6] as f64)
}

/// Assigns targets to the anchors of one frame. Per class: an anchor is positive when its best BEV IoU with a
/// ground truth of that class reaches `matched_threshold`, or when it is (one of) the best anchor(s) of some
/// ground truth with IoU > 0; background below `unmatched_threshold`; ignored in between.
#[must_use]
pub fn assign(grid: &AnchorGrid, classes: &[AnchorClassConfig], gt: &[GtBox], coder: &BoxCoder) -> Targets {
    let n = grid.len();
    let mut labels = vec![IGNORE; n];
    let mut matched = vec![-1i32; n];
    // Best IoU per anchor over the ground truth of its own class.
    let mut best = vec![0.0f32; n];
    let mut best_gt = vec![-1i32; n];
    // Sparse overlaps (anchor, gt, iou) > 0.
    let mut overlaps: Vec<(usize, usize, f32)> = Vec::new();
    let mut gt_best = vec![0.0f32; gt.len()];
    for (g, t) in gt.iter().enumerate() {
        let gb = to_box3(&t.boxes);
        let radius = 0.5 * t.boxes[3].hypot(t.boxes[4]) + grid.max_half_diag_m;
        if !radius.is_finite() {
            continue;
        }
        for a in grid.near(t.boxes[0], t.boxes[1], radius) {
            if grid.class_of(a) != t.class {
                continue;
            }
            let iou = vfield_geom::iou_bev(&to_box3(&grid.boxes[a]), &gb) as f32;
            if iou > 0.0 {
                overlaps.push((a, g, iou));
                if iou > best[a] {
                    best[a] = iou;
                    best_gt[a] = g as i32;
                }
                gt_best[g] = gt_best[g].max(iou);
            }
        }
    }
    let thresholds =
        |a: usize| classes.get(grid.class_of(a)).map_or((0.6, 0.45), |c| (c.matched_threshold, c.unmatched_threshold));
    let label_of = |g: usize| gt[g].class as i32 + 1;
    // 1. Each ground truth's best anchors (ties included).
    let force: Vec<(usize, usize)> =
        overlaps.iter().filter(|(_, g, iou)| *iou == gt_best[*g]).map(|(a, g, _)| (*a, *g)).collect();
    for &(a, g) in &force {
        labels[a] = label_of(g);
        matched[a] = g as i32;
    }
    // 2. Anchors over the matched threshold take their best ground truth.
    for a in 0..n {
        if best_gt[a] >= 0 && best[a] >= thresholds(a).0 {
            labels[a] = label_of(best_gt[a] as usize);
            matched[a] = best_gt[a];
        }
    }
    // 3. Background, then the forced matches again (a forced anchor below the unmatched threshold stays positive).
    for a in 0..n {
        if best[a] < thresholds(a).1 {
            labels[a] = BACKGROUND;
            matched[a] = -1;
        }
    }
    for &(a, g) in &force {
        labels[a] = label_of(g);
        matched[a] = g as i32;
    }
    let mut reg = vec![[0.0f32; 7]; n];
    let mut dir = vec![0u8; n];
    for a in 0..n {
        if labels[a] > 0 {
            let g = &gt[matched[a] as usize].boxes;
            reg[a] = coder.encode(g, &grid.boxes[a]);
            dir[a] = coder.dir_target(g[6]) as u8;
        }
    }
    Targets { labels, matched_gt: matched, reg, dir }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ModelConfig;

    fn tiny() -> (ModelConfig, AnchorGrid) {
        let cfg = crate::config::Config::builtin("tiny").unwrap().model;
        let g = AnchorGrid::new(&cfg);
        (cfg, g)
    }

    #[test]
    fn a_gt_on_an_anchor_is_positive_with_zero_residual() {
        let (cfg, grid) = tiny();
        let coder = BoxCoder::default();
        // Pick an anchor in the middle and put a car exactly there.
        let a = (16 * grid.fx + 10) * grid.per_location;
        let gt = [GtBox { boxes: grid.boxes[a], class: 0 }];
        let t = assign(&grid, &cfg.head.anchors, &gt, &coder);
        assert_eq!(t.labels[a], 1);
        assert_eq!(t.matched_gt[a], 0);
        assert!(t.reg[a].iter().all(|v| v.abs() < 1e-6));
        // The rotated anchor at the same place overlaps 1.6 x 1.6 / (2 * 6.24 - 2.56) ~ 0.26: background.
        assert_eq!(t.labels[a + 1], BACKGROUND);
        // Far away anchors are background, and nothing is ignored there.
        assert_eq!(t.labels[0], BACKGROUND);
        let pos = t.positives();
        assert!(pos.contains(&a));
        // Every positive overlaps the car at >= 0.6 or is its best anchor.
        for p in pos {
            let iou = vfield_geom::iou_bev(&to_box3(&grid.boxes[p]), &to_box3(&gt[0].boxes));
            assert!(iou >= 0.6 - 1e-6, "{p}: {iou}");
        }
    }

    #[test]
    fn an_awkward_gt_still_gets_its_best_anchor() {
        let (cfg, grid) = tiny();
        let coder = BoxCoder::default();
        // A small box at 45 degrees: no anchor reaches 0.6, the best one is forced positive.
        let gt = [GtBox { boxes: [10.1, 0.3, -1.0, 2.0, 1.0, 1.5, 0.785], class: 0 }];
        let t = assign(&grid, &cfg.head.anchors, &gt, &coder);
        let pos = t.positives();
        assert!(!pos.is_empty());
        let ious: Vec<f64> =
            pos.iter().map(|&p| vfield_geom::iou_bev(&to_box3(&grid.boxes[p]), &to_box3(&gt[0].boxes))).collect();
        assert!(ious.iter().all(|v| *v < 0.6));
        // Ignored anchors exist between the thresholds or none overlap that much; labels are all valid.
        assert!(t.labels.iter().all(|l| (-1..=1).contains(l)));
        for &p in &pos {
            let back = coder.decode(&t.reg[p], &grid.boxes[p]);
            for (b, g) in back.iter().zip(&gt[0].boxes) {
                assert!((b - g).abs() < 1e-4);
            }
        }
    }

    #[test]
    fn no_gt_means_all_background() {
        let (cfg, grid) = tiny();
        let t = assign(&grid, &cfg.head.anchors, &[], &BoxCoder::default());
        assert!(t.labels.iter().all(|l| *l == BACKGROUND));
    }

    #[test]
    fn between_thresholds_is_ignored() {
        let (cfg, grid) = tiny();
        let coder = BoxCoder::default();
        let a = (16 * grid.fx + 10) * grid.per_location;
        // Two cars: one exactly on anchor a, the other shifted so its best anchor has IoU in [0.45, 0.6) for
        // some neighbours.
        let mut b = grid.boxes[a];
        b[0] += 0.3;
        let gt = [GtBox { boxes: b, class: 0 }];
        let t = assign(&grid, &cfg.head.anchors, &gt, &coder);
        let gb = to_box3(&b);
        for (i, l) in t.labels.iter().enumerate() {
            let iou = vfield_geom::iou_bev(&to_box3(&grid.boxes[i]), &gb) as f32;
            if iou >= 0.6 {
                assert_eq!(*l, 1);
            } else if iou >= 0.45 && *l != 1 {
                assert_eq!(*l, IGNORE);
            } else if *l != 1 {
                assert_eq!(*l, BACKGROUND);
            }
        }
    }
}
