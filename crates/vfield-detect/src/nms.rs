//! Rotated bird's-eye-view non-maximum suppression with the exact overlap of `vfield_geom::iou_bev`, and the
//! decoding of raw head outputs into scored, direction-corrected boxes.

use vfield_geom::Box3;

use crate::anchors::{AnchorBox, AnchorGrid};
use crate::coder::BoxCoder;
use crate::config::PostConfig;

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

/// Box voting: the score-weighted mean of `boxes[kept]` and every box whose BEV IoU with it is at least
/// `vote_iou` (centre, size, and yaw as an offset modulo pi from the kept box's, so a member facing the other way
/// votes for the same footprint; the kept box's heading is kept). Boxes with a non-positive or non-finite score
/// or a non-finite parameter do not vote.
#[must_use]
pub fn vote(boxes: &[Box3], scores: &[f32], kept: usize, vote_iou: f64) -> Box3 {
    let k = boxes[kept];
    let rk = 0.5 * k.size.x.hypot(k.size.y);
    let (mut wsum, mut c, mut s, mut dyaw, mut voters) = (0.0f64, [0.0f64; 3], [0.0f64; 3], 0.0f64, 0usize);
    for (i, (b, &w)) in boxes.iter().zip(scores).enumerate() {
        let w = f64::from(w);
        if !(w > 0.0 && w.is_finite() && b.to_array().iter().all(|v| v.is_finite())) {
            continue;
        }
        let d = (b.center.x - k.center.x).hypot(b.center.y - k.center.y);
        if d >= rk + 0.5 * b.size.x.hypot(b.size.y) || vfield_geom::iou_bev(&k, b) < vote_iou {
            continue;
        }
        wsum += w;
        voters += usize::from(i != kept);
        for a in 0..3 {
            c[a] += w * b.center[a];
            s[a] += w * b.size[a];
        }
        dyaw += w * vfield_geom::wrap_angle(2.0 * (b.yaw - k.yaw)) / 2.0;
    }
    // A box with no other voter stays bit for bit as it is.
    if wsum <= 0.0 || voters == 0 {
        return k;
    }
    Box3::new(c.map(|v| v / wsum), s.map(|v| v / wsum), vfield_geom::wrap_angle(k.yaw + dyaw / wsum))
}

/// Sigmoid.
#[must_use]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Turns one frame's raw outputs into detections: class-agnostic scores (the best class per anchor), score
/// threshold, top `pre_nms_max`, decoding with the direction bin, rotated NMS, top `post_nms_max`, and box
/// voting among the NMS candidates when `post.vote_iou > 0` (see [`vote`]).
///
/// `cls_logits` is `[anchors * classes]`, `residuals` `[anchors * 7]`, `dir_logits` `[anchors * bins]` or empty.
#[must_use]
pub fn decode_frame(
    grid: &AnchorGrid,
    coder: &BoxCoder,
    post: &PostConfig,
    num_classes: usize,
    cls_logits: &[f32],
    residuals: &[f32],
    dir_logits: &[f32],
) -> Vec<Detection> {
    let n = grid.len();
    let c = num_classes.max(1);
    if cls_logits.len() < n * c || residuals.len() < n * 7 {
        return Vec::new();
    }
    let bins =
        if dir_logits.len() >= n * coder.num_dir_bins && coder.num_dir_bins > 0 { coder.num_dir_bins } else { 0 };
    let mut cand: Vec<(usize, usize, f32)> = (0..n)
        .filter_map(|a| {
            let row = &cls_logits[a * c..(a + 1) * c];
            let (k, best) = row
                .iter()
                .enumerate()
                .fold((0, f32::NEG_INFINITY), |acc, (k, v)| if *v > acc.1 { (k, *v) } else { acc });
            let s = sigmoid(best);
            (s >= post.score_threshold && s.is_finite()).then_some((a, k, s))
        })
        .collect();
    cand.sort_by(|x, y| y.2.total_cmp(&x.2).then(x.0.cmp(&y.0)));
    cand.truncate(post.pre_nms_max);
    let mut boxes = Vec::with_capacity(cand.len());
    let mut scores = Vec::with_capacity(cand.len());
    for &(a, _, s) in &cand {
        let r: [f32; 7] = std::array::from_fn(|i| residuals[a * 7 + i]);
        let mut b: AnchorBox = coder.decode(&r, &grid.boxes[a]);
        if bins > 0 {
            let row = &dir_logits[a * bins..(a + 1) * bins];
            let bin = row
                .iter()
                .enumerate()
                .fold((0, f32::NEG_INFINITY), |acc, (k, v)| if *v > acc.1 { (k, *v) } else { acc })
                .0;
            b[6] = coder.apply_direction(b[6], bin);
        }
        boxes.push(Box3::new(
            [b[0] as f64, b[1] as f64, b[2] as f64],
            [b[3] as f64, b[4] as f64, b[5] as f64],
            vfield_geom::wrap_angle(b[6] as f64),
        ));
        scores.push(s);
    }
    let finite: Vec<bool> = boxes.iter().map(|b| b.to_array().iter().all(|v| v.is_finite())).collect();
    let keep = nms_bev(
        &boxes,
        &scores.iter().zip(&finite).map(|(s, f)| if *f { *s } else { -1.0 }).collect::<Vec<_>>(),
        post.nms_iou_threshold as f64,
        post.post_nms_max,
    );
    let voting: Vec<f32> = scores.iter().zip(&finite).map(|(s, f)| if *f { *s } else { 0.0 }).collect();
    keep.into_iter()
        .filter(|&i| finite[i])
        .map(|i| {
            let box3 = if post.vote_iou > 0.0 { vote(&boxes, &voting, i, f64::from(post.vote_iou)) } else { boxes[i] };
            Detection { box3, score: scores[i], class: cand[i].1, anchor: cand[i].0 }
        })
        .collect()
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

    #[test]
    fn decode_picks_the_confident_anchor() {
        let cfg = crate::config::Config::builtin("tiny").unwrap();
        let grid = AnchorGrid::new(&cfg.model);
        let coder = BoxCoder::default();
        let n = grid.len();
        let mut cls = vec![-10.0f32; n];
        let mut res = vec![0.0f32; n * 7];
        let mut dir = vec![0.0f32; n * 2];
        let a = (10 * grid.fx + 7) * grid.per_location;
        cls[a] = 3.0;
        cls[a + 2] = 1.0; // the neighbour, overlapping: suppressed
        res[a * 7] = 0.05;
        dir[a * 2 + 1] = 1.0;
        let dets = decode_frame(&grid, &coder, &cfg.post, 1, &cls, &res, &dir);
        assert_eq!(dets.len(), 1);
        let d = dets[0];
        assert_eq!(d.anchor, a);
        assert!((d.score - sigmoid(3.0)).abs() < 1e-6);
        let diag = (3.9f32).hypot(1.6);
        assert!((d.box3.center.x as f32 - (grid.boxes[a][0] + 0.05 * diag)).abs() < 1e-4);
        // Anchor yaw 0, bin 1: heading 0 (the bin of yaw 0 is 1, see the coder).
        assert!(d.box3.yaw.abs() < 1e-4, "{}", d.box3.yaw);

        // With voting, the kept box moves towards the suppressed neighbour by its share of the scores.
        let mut post = cfg.post.clone();
        post.vote_iou = 0.3;
        let voted = decode_frame(&grid, &coder, &post, 1, &cls, &res, &dir);
        assert_eq!(voted.len(), 1);
        let decoded = |i: usize| {
            let r: [f32; 7] = std::array::from_fn(|k| res[i * 7 + k]);
            let b = coder.decode(&r, &grid.boxes[i]).map(f64::from);
            Box3::new([b[0], b[1], b[2]], [b[3], b[4], b[5]], b[6])
        };
        let (ka, kb) = (decoded(a), decoded(a + 2));
        assert!(vfield_geom::iou_bev(&ka, &kb) >= 0.3, "the neighbour must overlap for this test");
        let (wa, wb) = (f64::from(sigmoid(3.0)), f64::from(sigmoid(1.0)));
        let want = (wa * ka.center.x + wb * kb.center.x) / (wa + wb);
        assert!((voted[0].box3.center.x - want).abs() < 1e-4, "{} vs {want}", voted[0].box3.center.x);
        assert_eq!((voted[0].score, voted[0].anchor), (d.score, d.anchor));
    }

    #[test]
    fn voting_averages_overlapping_boxes_by_score() {
        let boxes = [
            Box3::new([10.0, 0.0, -1.0], [4.0, 1.6, 1.5], 0.1),
            // Overlaps the first (IoU about 0.8), facing the other way: votes for the same footprint.
            Box3::new([10.3, 0.1, -0.9], [4.2, 1.6, 1.6], 0.2 + std::f64::consts::PI),
            // Overlaps by less than 0.5: no vote.
            Box3::new([12.5, 0.0, -1.0], [4.0, 1.6, 1.5], 0.1),
            // Not finite, or no score: no vote.
            Box3::new([10.0, 0.0, f64::NAN], [4.0, 1.6, 1.5], 0.1),
            Box3::new([10.1, 0.0, -5.0], [4.0, 1.6, 1.5], 0.1),
        ];
        let scores = [0.6f32, 0.2, 0.9, 0.9, 0.0];
        assert!(vfield_geom::iou_bev(&boxes[0], &boxes[1]) > 0.5);
        assert!(vfield_geom::iou_bev(&boxes[0], &boxes[2]) < 0.5);
        let v = vote(&boxes, &scores, 0, 0.5);
        let (w0, w1) = (0.6f64, f64::from(0.2f32));
        let mean = |a: f64, b: f64| (w0 * a + w1 * b) / (w0 + w1);
        assert!((v.center.x - mean(10.0, 10.3)).abs() < 1e-6);
        assert!((v.center.z - mean(-1.0, -0.9)).abs() < 1e-6);
        assert!((v.size.x - mean(4.0, 4.2)).abs() < 1e-6 && (v.size.z - mean(1.5, 1.6)).abs() < 1e-6);
        // Yaw: 0.1 plus the mean offset modulo pi (0.1 for the second box); the kept box's heading stays.
        assert!((v.yaw - mean(0.1, 0.2)).abs() < 1e-6, "{}", v.yaw);
        // A threshold above every overlap leaves the box as it is.
        assert_eq!(vote(&boxes, &scores, 0, 0.99), boxes[0]);
    }
}
