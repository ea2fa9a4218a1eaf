//! The adversarial loss of 3D-VField (Sec. 3.1, after Tu et al. 2020): over the proposals `q` scoring `s > 0.1`,
//! `L_adv = sum_q -IoU3D(q*, q) log(1 - s)`, `q*` the deformed object `q` overlaps most, the IoU a constant weight.
//! Computed as `IoU * softplus(logit)`, which equals `-IoU log(1 - sigmoid(logit))` without its cancellation.

use burn::prelude::*;
use burn::tensor::activation::softplus;
use vfield_detect::{AnchorProposal, DetectError, Detector, Proposals};
use vfield_geom::Box3;

/// Which proposals count.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdvLossSpec {
    /// Proposals scoring at least this take part (the paper: 0.1).
    pub min_score: f32,
    /// The attacked class (its index in the detector's classes); a proposal counts when this is its best class.
    pub class: usize,
}

impl Default for AdvLossSpec {
    fn default() -> Self {
        Self { min_score: 0.1, class: 0 }
    }
}

/// The loss of one batch and what went into it.
#[derive(Debug, Clone)]
pub struct AdvLoss {
    /// `L_adv`, a scalar, differentiable back to the displacements (zero and constant when no proposal counts).
    pub value: Tensor<1>,
    /// Its value on the host.
    pub host: f64,
    /// Proposals that took part (score above the threshold, overlapping a deformed object).
    pub proposals: usize,
}

/// The weight of each relevant proposal: `(index into records, IoU3D with the deformed object of its frame it
/// overlaps most)`, for records of `spec.class` that overlap some object of `targets[frame]` at all.
///
/// Each frame's candidates and targets are prepared once and compared as a matrix (`iou_3d_matrix`, bitwise
/// `iou_3d` of each pair, far pairs rejected before the clip): with an untrained detector every anchor counts,
/// 107,136 of them a frame on the kitti profile.
#[must_use]
pub fn weights(records: &[AnchorProposal], targets: &[Vec<Box3>], spec: &AdvLossSpec) -> Vec<(usize, f64)> {
    let candidates: Vec<usize> = records
        .iter()
        .enumerate()
        .filter(|(_, r)| {
            r.class == spec.class && r.score >= spec.min_score && targets.get(r.frame).is_some_and(|t| !t.is_empty())
        })
        .map(|(i, _)| i)
        .collect();
    let mut out = Vec::new();
    // Runs of one frame: records come frame by frame, and a frame split into several runs is still right.
    for run in candidates.chunk_by(|&a, &b| records[a].frame == records[b].frame) {
        let boxes: Vec<Box3> = run.iter().map(|&i| records[i].box3).collect();
        // Column j holds `iou_3d(target, boxes[j])` for every target of the frame.
        let m = vfield_geom::iou_3d_matrix(&targets[records[run[0]].frame], &boxes);
        for (j, &i) in run.iter().enumerate() {
            let best = m.column(j).iter().copied().fold(0.0, f64::max);
            if best > 0.0 {
                out.push((i, best));
            }
        }
    }
    out
}

/// `L_adv` of a forward pass whose frames deformed the objects `targets[frame]` (their ground-truth boxes).
///
/// # Errors
/// The detector's, from decoding the proposals.
pub fn adversarial_loss(
    detector: &dyn Detector,
    proposals: &Proposals,
    targets: &[Vec<Box3>],
    spec: &AdvLossSpec,
) -> Result<AdvLoss, DetectError> {
    let device = proposals.cls_logits.device();
    let records = detector.decode_all(proposals, spec.min_score)?;
    let w = weights(&records, targets, spec);
    if w.is_empty() {
        return Ok(AdvLoss { value: Tensor::zeros([1], &device), host: 0.0, proposals: 0 });
    }
    let kept: Vec<AnchorProposal> = w.iter().map(|&(i, _)| records[i]).collect();
    let n = kept.len();
    let iou =
        Tensor::<1>::from_data(TensorData::new(w.iter().map(|&(_, v)| v as f32).collect::<Vec<_>>(), [n]), &device);
    let value = (softplus(proposals.gather_logits(&kept), 1.0) * iou).sum();
    let host = f64::from(value.clone().detach().into_scalar::<f32>());
    Ok(AdvLoss { value, host, proposals: n })
}

#[cfg(test)]
mod tests {
    use super::*;
    use vfield_detect::{Detection, PointBatch};

    /// A detector whose decoded proposals are given: the loss sees only `decode_all` and the logits.
    #[derive(Debug)]
    struct Given(Vec<AnchorProposal>);

    impl Detector for Given {
        fn class_names(&self) -> Vec<String> {
            vec!["Car".into()]
        }
        fn device(&self) -> Device {
            Device::flex()
        }
        fn freeze(self) -> Self {
            self
        }
        fn is_frozen(&self) -> bool {
            true
        }
        fn forward(&self, _: &PointBatch<'_>, _: Option<Tensor<2>>) -> Result<Proposals, DetectError> {
            Err(DetectError::ProposalShape { frames: 0, anchors: 0, expected: 0 })
        }
        fn decode_all(&self, _: &Proposals, min_score: f32) -> Result<Vec<AnchorProposal>, DetectError> {
            Ok(self.0.iter().copied().filter(|r| r.score >= min_score).collect())
        }
        fn predict(&self, _: &PointBatch<'_>) -> Result<Vec<Vec<Detection>>, DetectError> {
            Ok(Vec::new())
        }
    }

    proptest::proptest! {
        /// The prepared, per-frame matrix gives the weights of the definition, bit for bit: every record of the
        /// class above the threshold, its best `iou_3d` over its frame's targets, kept when positive; frames in
        /// any order, frames without targets or beyond the list.
        #[test]
        fn weights_match_the_definition(
            raw in proptest::collection::vec(
                (0usize..4, 0usize..2, 0.0f32..1.0, -6.0f64..6.0, -3.0f64..3.0, 2.0f64..5.0, 0.0f64..3.2),
                0..60,
            ),
            cars in proptest::collection::vec((0usize..3, -6.0f64..6.0, -3.0f64..3.0, 0.0f64..3.2), 0..6),
            min_score in 0.0f32..0.5,
        ) {
            let records: Vec<AnchorProposal> = raw
                .iter()
                .enumerate()
                .map(|(anchor, &(frame, class, score, x, y, l, yaw))| AnchorProposal {
                    frame,
                    anchor,
                    class,
                    score,
                    box3: Box3::new([x, y, -1.0], [l, 1.8, 1.5], yaw),
                })
                .collect();
            let mut targets = vec![Vec::new(); 3];
            for &(frame, x, y, yaw) in &cars {
                targets[frame].push(Box3::new([x, y, -0.8], [4.0, 1.7, 1.6], yaw));
            }
            let spec = AdvLossSpec { min_score, class: 0 };
            let want: Vec<(usize, f64)> = records
                .iter()
                .enumerate()
                .filter(|(_, r)| r.class == spec.class && r.score >= spec.min_score)
                .filter_map(|(i, r)| {
                    let best = targets.get(r.frame)?.iter().map(|t| vfield_geom::iou_3d(t, &r.box3)).fold(0.0, f64::max);
                    (best > 0.0).then_some((i, best))
                })
                .collect();
            let got = weights(&records, &targets, &spec);
            proptest::prop_assert_eq!(got.len(), want.len());
            for (g, w) in got.iter().zip(&want) {
                proptest::prop_assert_eq!(g.0, w.0);
                proptest::prop_assert_eq!(g.1.to_bits(), w.1.to_bits());
            }
        }
    }

    fn sigmoid(x: f32) -> f32 {
        1.0 / (1.0 + (-x).exp())
    }

    /// Five proposals over two frames, one deformed car in frame 0 (4 x 2 x 2 m at x = 10): shifted along x by
    /// `d` a copy overlaps it by `(4 - d) / (4 + d)`, so 4/9 m gives IoU 0.8 and 4/3 m gives 0.5.
    #[test]
    fn hand_computed_loss_and_gradient() {
        let target = Box3::new([10.0, 0.0, -1.0], [4.0, 2.0, 2.0], 0.0);
        let at = |dx: f64| Box3::new([10.0 + dx, 0.0, -1.0], [4.0, 2.0, 2.0], 0.0);
        let logits = [4.0f32.ln(), 0.0, (0.05f32 / 0.95).ln(), 2.0, 3.0];
        let rec = |frame: usize, anchor: usize, box3: Box3| AnchorProposal {
            frame,
            anchor,
            class: 0,
            score: sigmoid(logits[anchor]),
            box3,
        };
        let records = vec![
            rec(0, 0, at(4.0 / 9.0)), // IoU 0.8, s = 0.8
            rec(0, 1, at(4.0 / 3.0)), // IoU 0.5, s = 0.5
            rec(0, 2, at(0.0)),       // IoU 1, but s = 0.05 < 0.1
            rec(0, 3, at(30.0)),      // overlaps nothing
            AnchorProposal { frame: 1, anchor: 4, class: 0, score: sigmoid(3.0), box3: at(0.0) }, // frame 1: no target
        ];
        let device = Device::flex().autodiff();
        let mut values = vec![0.0f32; 10];
        values[..5].copy_from_slice(&logits);
        values[9] = 3.0;
        let cls = Tensor::<3>::from_data(TensorData::new(values, [2, 5, 1]), &device).require_grad();
        let proposals = Proposals {
            cls_logits: cls.clone(),
            box_residuals: Tensor::zeros([2, 5, 7], &device),
            dir_logits: None,
            used_points: vec![Vec::new(); 2],
        };
        let targets = vec![vec![target], Vec::new()];
        let loss = adversarial_loss(&Given(records), &proposals, &targets, &AdvLossSpec::default()).unwrap();
        let want = 0.8 * 5.0f64.ln() + 0.5 * 2.0f64.ln();
        assert_eq!(loss.proposals, 2);
        assert!((loss.host - want).abs() < 1e-5, "{} vs {want}", loss.host);
        // d/dx IoU softplus(x) = IoU sigmoid(x): 0.8 * 0.8 and 0.5 * 0.5; nothing for the others.
        let g: Vec<f32> = cls.grad(&loss.value.backward()).unwrap().into_data().try_into_vec().unwrap();
        let want_g = [0.64f32, 0.25, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        for (a, b) in g.iter().zip(want_g) {
            assert!((a - b).abs() < 1e-5, "{g:?}");
        }
        // A large logit stays finite (softplus, not log(1 - sigmoid)).
        let big = Tensor::<3>::from_data(TensorData::new(vec![60.0f32; 10], [2, 5, 1]), &device);
        let p = Proposals { cls_logits: big, ..proposals };
        let r = [AnchorProposal { frame: 0, anchor: 0, class: 0, score: 1.0, box3: target }];
        let l = adversarial_loss(&Given(r.to_vec()), &p, &targets, &AdvLossSpec::default()).unwrap();
        assert!((l.host - 60.0).abs() < 1e-3, "{}", l.host);
    }
}
