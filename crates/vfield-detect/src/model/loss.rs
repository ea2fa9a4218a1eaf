//! The PointPillars losses (OpenPCDet `AnchorHeadTemplate`): sigmoid focal loss on every non-ignored anchor,
//! smooth L1 on the 7 residuals of positives with the sine-difference angle, and the direction classifier.

use burn::prelude::*;
use burn::tensor::activation::{log_softmax, relu, sigmoid};

use crate::config::LossConfig;
use crate::model::head::HeadOutput;
use crate::targets::Targets;

/// The three loss terms (weighted) and their sum.
#[derive(Debug, Clone)]
pub struct LossParts {
    /// `cls + loc + dir`, a scalar `[1]`.
    pub total: Tensor<1>,
    /// Weighted focal loss.
    pub cls: Tensor<1>,
    /// Weighted box regression loss.
    pub loc: Tensor<1>,
    /// Weighted direction loss (zero without the classifier).
    pub dir: Tensor<1>,
    /// Positive anchors in the batch.
    pub positives: usize,
}

/// Sigmoid focal loss per element (Lin et al. 2017), numerically stable form of OpenPCDet
/// `SigmoidFocalClassificationLoss`.
#[must_use]
pub fn sigmoid_focal(logits: Tensor<3>, targets: Tensor<3>, alpha: f32, gamma: f32) -> Tensor<3> {
    let p = sigmoid(logits.clone());
    let one_minus_t = targets.clone().neg().add_scalar(1.0);
    let pt = targets.clone() * p.clone().neg().add_scalar(1.0) + one_minus_t.clone() * p;
    let alpha_w = targets.clone().mul_scalar(alpha) + one_minus_t.mul_scalar(1.0 - alpha);
    let modulating =
        if (gamma - 2.0).abs() < f32::EPSILON { pt.clone() * pt } else { pt.clamp_min(1e-12).powf_scalar(gamma) };
    // max(x, 0) - x t + log(1 + exp(-|x|))
    let bce = relu(logits.clone()) - logits.clone() * targets + logits.abs().neg().exp().log1p();
    alpha_w * modulating * bce
}

/// Smooth L1 per element: `0.5 d^2 / beta` below `beta`, `|d| - 0.5 beta` above.
#[must_use]
pub fn smooth_l1(diff: Tensor<2>, beta: f32) -> Tensor<2> {
    let n = diff.abs();
    if beta < 1e-5 {
        return n;
    }
    let small = n.clone().clamp_max(beta);
    small.clone() * small.clone().mul_scalar(0.5 / beta) + (n - small)
}

/// The losses of a batch against its targets (one [`Targets`] per frame, in batch order).
#[must_use]
pub fn loss(out: &HeadOutput, targets: &[Targets], cfg: &LossConfig) -> LossParts {
    let [b, a, c] = out.cls.dims();
    let device = out.cls.device();
    let mut cls_t = vec![0.0f32; b * a * c];
    let mut cls_w = vec![0.0f32; b * a];
    let mut pos_index: Vec<i64> = Vec::new();
    let mut reg_t: Vec<f32> = Vec::new();
    let mut pos_w: Vec<f32> = Vec::new();
    let mut dir_t: Vec<f32> = Vec::new();
    let bins = out.dir.as_ref().map_or(0, |d| d.dims()[2]);
    for (f, t) in targets.iter().enumerate().take(b) {
        let npos = t.labels.iter().filter(|l| **l > 0).count();
        let norm = 1.0 / npos.max(1) as f32;
        for (i, &l) in t.labels.iter().enumerate().take(a) {
            if l >= 0 {
                cls_w[f * a + i] = norm;
            }
            if l > 0 {
                let k = (l - 1) as usize;
                if k < c {
                    cls_t[(f * a + i) * c + k] = 1.0;
                }
                pos_index.push((f * a + i) as i64);
                reg_t.extend_from_slice(&t.reg[i]);
                pos_w.push(norm);
                for k in 0..bins {
                    dir_t.push(if usize::from(t.dir[i]) == k { 1.0 } else { 0.0 });
                }
            }
        }
    }
    let bsz = b.max(1) as f32;
    let cls_t = Tensor::<3>::from_data(TensorData::new(cls_t, [b, a, c]), &device);
    let cls_w = Tensor::<3>::from_data(TensorData::new(cls_w, [b, a, 1]), &device);
    let focal = sigmoid_focal(out.cls.clone(), cls_t, cfg.focal_alpha, cfg.focal_gamma) * cls_w;
    let cls = focal.sum().mul_scalar(cfg.cls_weight / bsz);
    let np = pos_index.len();
    let (loc, dir) = if np == 0 {
        let zero = (out.reg.clone().sum() * 0.0).reshape([1]);
        (zero.clone(), zero)
    } else {
        let idx = Tensor::<1, Int>::from_data(TensorData::new(pos_index, [np]), &device);
        let reg = out.reg.clone().reshape([b * a, 7]).select(0, idx.clone());
        let reg_t = Tensor::<2>::from_data(TensorData::new(reg_t, [np, 7]), &device);
        let w = Tensor::<2>::from_data(TensorData::new(pos_w, [np, 1]), &device);
        // Sine difference: sin(p - t) = sin p cos t - cos p sin t, split across the two sides as OpenPCDet does.
        let p6 = reg.clone().slice([0..np, 6..7]);
        let t6 = reg_t.clone().slice([0..np, 6..7]);
        let p_sin = p6.clone().sin() * t6.clone().cos();
        let t_sin = p6.cos() * t6.sin();
        let pred = Tensor::cat(vec![reg.slice([0..np, 0..6]), p_sin], 1);
        let targ = Tensor::cat(vec![reg_t.slice([0..np, 0..6]), t_sin], 1);
        let code_w = Tensor::<2>::from_data(TensorData::new(cfg.code_weights.to_vec(), [1, 7]), &device);
        let l1 = smooth_l1(pred - targ, cfg.smooth_l1_beta) * code_w * w.clone();
        let loc = l1.sum().mul_scalar(cfg.loc_weight / bsz);
        let dir = match &out.dir {
            Some(d) if bins > 0 => {
                let logits = d.clone().reshape([b * a, bins]).select(0, idx);
                let t = Tensor::<2>::from_data(TensorData::new(dir_t, [np, bins]), &device);
                let ce = (log_softmax(logits, 1) * t).sum_dim(1).neg() * w;
                ce.sum().mul_scalar(cfg.dir_weight / bsz)
            }
            _ => loc.clone() * 0.0,
        };
        (loc, dir)
    };
    let total = cls.clone() + loc.clone() + dir.clone();
    LossParts { total, cls, loc, dir, positives: np }
}
