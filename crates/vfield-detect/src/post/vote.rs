//! Box voting (weighted NMS): each kept box becomes the score-weighted mean of the NMS candidates that overlap it,
//! which evens out the single anchor's noisy regression (docs/METHOD.md, the small profile).

use vfield_geom::Box3;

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

#[cfg(test)]
mod tests {
    use super::*;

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
