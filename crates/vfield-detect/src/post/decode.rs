//! The one decoder of raw head outputs: per anchor the best class and its score, the box from the anchor and its
//! residuals with the direction bin applied. [`decode_frame`] (score threshold, NMS, voting: what `predict`
//! returns) and [`decode_anchors`] (every proposal above a score, for the adversarial loss) both stand on it.

use vfield_geom::Box3;

use crate::config::PostConfig;
use crate::model::anchors::AnchorGrid;
use crate::post::coder::BoxCoder;
use crate::post::nms::{Detection, nms_bev};
use crate::post::vote::vote;

/// Sigmoid.
#[must_use]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// The raw outputs of one frame on the host: `cls_logits` `[anchors * classes]`, `residuals` `[anchors * 7]`,
/// `dir_logits` `[anchors * bins]` or empty.
#[derive(Debug, Clone, Copy)]
pub struct FrameOutputs<'a> {
    /// Class logits.
    pub cls_logits: &'a [f32],
    /// Box residuals.
    pub residuals: &'a [f32],
    /// Direction logits (empty without a direction classifier).
    pub dir_logits: &'a [f32],
    /// Classes per anchor.
    pub num_classes: usize,
}

/// Index and value of the largest entry (the first on ties; `(0, -inf)` for an empty row).
fn argmax(row: &[f32]) -> (usize, f32) {
    row.iter().enumerate().fold((0, f32::NEG_INFINITY), |acc, (k, v)| if *v > acc.1 { (k, *v) } else { acc })
}

/// Decodes the anchors of one frame against `grid` and `coder`.
#[derive(Debug, Clone, Copy)]
pub struct Decoder<'a> {
    grid: &'a AnchorGrid,
    coder: &'a BoxCoder,
    out: FrameOutputs<'a>,
    classes: usize,
    bins: usize,
}

impl<'a> Decoder<'a> {
    /// `None` when the outputs are shorter than the grid needs.
    #[must_use]
    pub fn new(grid: &'a AnchorGrid, coder: &'a BoxCoder, out: FrameOutputs<'a>) -> Option<Self> {
        let n = grid.len();
        let classes = out.num_classes.max(1);
        if out.cls_logits.len() < n * classes || out.residuals.len() < n * 7 {
            return None;
        }
        let b = coder.num_dir_bins;
        let bins = if b > 0 && out.dir_logits.len() >= n * b { b } else { 0 };
        Some(Self { grid, coder, out, classes, bins })
    }

    /// Anchors in the grid.
    #[must_use]
    pub fn len(&self) -> usize {
        self.grid.len()
    }

    /// Whether the grid has no anchor.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.grid.len() == 0
    }

    /// The best class of anchor `a` and its score.
    #[must_use]
    pub fn best_class(&self, a: usize) -> (usize, f32) {
        let c = self.classes;
        let (k, logit) = argmax(&self.out.cls_logits[a * c..(a + 1) * c]);
        (k, sigmoid(logit))
    }

    /// The box of anchor `a`: residuals decoded on the anchor, the heading set by the direction bin.
    #[must_use]
    pub fn box_of(&self, a: usize) -> Box3 {
        let r: [f32; 7] = std::array::from_fn(|i| self.out.residuals[a * 7 + i]);
        let mut b = self.coder.decode(&r, &self.grid.boxes[a]);
        if self.bins > 0 {
            let bin = argmax(&self.out.dir_logits[a * self.bins..(a + 1) * self.bins]).0;
            b[6] = self.coder.apply_direction(b[6], bin);
        }
        Box3::new(
            [f64::from(b[0]), f64::from(b[1]), f64::from(b[2])],
            [f64::from(b[3]), f64::from(b[4]), f64::from(b[5])],
            vfield_geom::wrap_angle(f64::from(b[6])),
        )
    }

    /// `(anchor, class, score)` of every anchor whose best score is finite and at least `min_score`, in anchor
    /// order.
    #[must_use]
    pub fn candidates(&self, min_score: f32) -> Vec<(usize, usize, f32)> {
        (0..self.len())
            .filter_map(|a| {
                let (k, s) = self.best_class(a);
                (s >= min_score && s.is_finite()).then_some((a, k, s))
            })
            .collect()
    }
}

/// `(anchor, class, score, box)` of every anchor of one frame scoring at least `min_score`, in anchor order (empty
/// when the outputs do not fit the grid).
#[must_use]
pub fn decode_anchors(
    grid: &AnchorGrid,
    coder: &BoxCoder,
    out: FrameOutputs<'_>,
    min_score: f32,
) -> Vec<(usize, usize, f32, Box3)> {
    let Some(d) = Decoder::new(grid, coder, out) else { return Vec::new() };
    d.candidates(min_score).into_iter().map(|(a, k, s)| (a, k, s, d.box_of(a))).collect()
}

/// Turns one frame's raw outputs into detections: class-agnostic scores (the best class per anchor), score
/// threshold, top `pre_nms_max`, decoding with the direction bin, rotated NMS, top `post_nms_max`, and box
/// voting among the NMS candidates when `post.vote_iou > 0` (see [`vote`]).
#[must_use]
pub fn decode_frame(grid: &AnchorGrid, coder: &BoxCoder, post: &PostConfig, out: FrameOutputs<'_>) -> Vec<Detection> {
    let Some(d) = Decoder::new(grid, coder, out) else { return Vec::new() };
    let mut cand = d.candidates(post.score_threshold);
    cand.sort_by(|x, y| y.2.total_cmp(&x.2).then(x.0.cmp(&y.0)));
    cand.truncate(post.pre_nms_max);
    let boxes: Vec<Box3> = cand.iter().map(|&(a, _, _)| d.box_of(a)).collect();
    let scores: Vec<f32> = cand.iter().map(|c| c.2).collect();
    let finite: Vec<bool> = boxes.iter().map(|b| b.to_array().iter().all(|v| v.is_finite())).collect();
    let keep = nms_bev(
        &boxes,
        &scores.iter().zip(&finite).map(|(s, f)| if *f { *s } else { -1.0 }).collect::<Vec<_>>(),
        f64::from(post.nms_iou_threshold),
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

    fn outputs<'a>(cls: &'a [f32], res: &'a [f32], dir: &'a [f32]) -> FrameOutputs<'a> {
        FrameOutputs { cls_logits: cls, residuals: res, dir_logits: dir, num_classes: 1 }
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
        let dets = decode_frame(&grid, &coder, &cfg.post, outputs(&cls, &res, &dir));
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
        let voted = decode_frame(&grid, &coder, &post, outputs(&cls, &res, &dir));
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

        // The same decoding serves every proposal above a score: the confident anchor and its neighbour, boxes as
        // decode_frame's before voting.
        let all = decode_anchors(&grid, &coder, outputs(&cls, &res, &dir), 0.5);
        assert_eq!(all.iter().map(|p| p.0).collect::<Vec<_>>(), vec![a, a + 2]);
        assert_eq!((all[0].1, all[0].2, all[0].3), (0, sigmoid(3.0), d.box3));
        assert!(decode_anchors(&grid, &coder, outputs(&cls[..3], &res, &dir), 0.0).is_empty());
    }
}
