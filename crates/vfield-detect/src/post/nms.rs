//! Rotated bird's-eye-view non-maximum suppression with the exact overlap of `vfield_geom::iou_bev`, and the
//! [`Detection`] record it keeps.

use vfield_geom::Box3;

/// One detection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// The box in the LiDAR frame.
    pub box3: Box3,
    /// Confidence in `[0, 1]`.
    pub score: f32,
    /// Class index.
    pub class: usize,
    /// The anchor it came from.
    pub anchor: usize,
}

/// Greedy NMS: indices of the kept boxes, highest score first. A box is dropped when its BEV IoU with a kept box
/// exceeds `iou_threshold`. Ties in score keep the lower index first (stable), so the result is deterministic.
#[must_use]
pub fn nms_bev(boxes: &[Box3], scores: &[f32], iou_threshold: f64, max_keep: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..boxes.len().min(scores.len())).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
    let mut keep: Vec<usize> = Vec::new();
    for i in order {
        if keep.len() >= max_keep {
            break;
        }
        // Cheap rejection: boxes farther apart than their half-diagonals cannot overlap.
        let bi = &boxes[i];
        let ri = 0.5 * bi.size.x.hypot(bi.size.y);
        let suppressed = keep.iter().any(|&k| {
            let bk = &boxes[k];
            let rk = 0.5 * bk.size.x.hypot(bk.size.y);
            let d = (bi.center.x - bk.center.x).hypot(bi.center.y - bk.center.y);
            d < ri + rk && vfield_geom::iou_bev(bi, bk) > iou_threshold
        });
        if !suppressed {
            keep.push(i);
        }
    }
    keep
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn car(x: f64, y: f64, yaw: f64) -> Box3 {
        Box3::new([x, y, -1.0], [3.9, 1.6, 1.5], yaw)
    }

    #[test]
    fn suppresses_overlaps_keeps_the_rest() {
        let boxes = [car(10.0, 0.0, 0.0), car(10.3, 0.1, 0.05), car(20.0, 0.0, 0.0), car(10.0, 0.0, 1.57)];
        let scores = [0.8, 0.9, 0.5, 0.7];
        let keep = nms_bev(&boxes, &scores, 0.5, 10);
        // 1 beats 0 (IoU high); 3 (rotated) overlaps 1 by less than 0.5; 2 is far.
        assert_eq!(keep, vec![1, 3, 2]);
        assert_eq!(nms_bev(&boxes, &scores, 0.01, 10), vec![1, 2]);
        assert_eq!(nms_bev(&boxes, &scores, 0.5, 2), vec![1, 3]);
    }

    proptest! {
        #[test]
        fn kept_boxes_do_not_overlap(xs in proptest::collection::vec((0.0f64..30.0, -5.0f64..5.0, -3.0f64..3.0, 0.0f32..1.0), 1..40)) {
            let boxes: Vec<Box3> = xs.iter().map(|(x, y, r, _)| car(*x, *y, *r)).collect();
            let scores: Vec<f32> = xs.iter().map(|t| t.3).collect();
            let keep = nms_bev(&boxes, &scores, 0.1, 1000);
            for (i, &a) in keep.iter().enumerate() {
                for &b in &keep[i + 1..] {
                    prop_assert!(vfield_geom::iou_bev(&boxes[a], &boxes[b]) <= 0.1 + 1e-12);
                    prop_assert!(scores[a] >= scores[b]);
                }
            }
            // Every dropped box overlaps a kept box with a higher or equal score.
            for d in 0..boxes.len() {
                if !keep.contains(&d) {
                    prop_assert!(keep.iter().any(|&k| scores[k] >= scores[d] && vfield_geom::iou_bev(&boxes[k], &boxes[d]) > 0.1));
                }
            }
        }
    }
}
