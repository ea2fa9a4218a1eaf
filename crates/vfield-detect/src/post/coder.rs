//! The one box coder used by the targets, the loss and the decoder (OpenPCDet's `ResidualCoder` and the
//! direction-bin rules of `AnchorHeadTemplate`): 7 residuals, the sine-difference angle, direction bins.

use std::f32::consts::TAU;

use crate::model::anchors::AnchorBox;

/// Residual coding of boxes against anchors, plus the direction bins of the heading classifier.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxCoder {
    /// Direction bins (2 for PointPillars).
    pub num_dir_bins: usize,
    /// OpenPCDet `DIR_OFFSET`, radians.
    pub dir_offset_rad: f32,
    /// OpenPCDet `DIR_LIMIT_OFFSET`.
    pub dir_limit_offset: f32,
}

impl Default for BoxCoder {
    // OpenPCDet writes DIR_OFFSET as the literal 0.78539, a hair below pi / 4; kept for identical bins.
    #[allow(clippy::approx_constant)]
    fn default() -> Self {
        Self { num_dir_bins: 2, dir_offset_rad: 0.78539, dir_limit_offset: 0.0 }
    }
}

/// `val - floor(val / period + offset) * period` (OpenPCDet `limit_period`): maps into `[-offset * period,
/// (1 - offset) * period)`.
#[must_use]
pub fn limit_period(val: f32, offset: f32, period: f32) -> f32 {
    val - (val / period + offset).floor() * period
}

impl BoxCoder {
    /// Residuals of `gt` against `anchor`: `dx / d, dy / d, dz / h_a, log(l / l_a), log(w / w_a), log(h / h_a),
    /// yaw - yaw_a` with `d` the anchor's BEV diagonal. Sizes are floored at 1e-5 as in OpenPCDet.
    #[must_use]
    pub fn encode(&self, gt: &AnchorBox, anchor: &AnchorBox) -> [f32; 7] {
        let a = anchor;
        let la = a[3].max(1e-5);
        let wa = a[4].max(1e-5);
        let ha = a[5].max(1e-5);
        let diag = la.hypot(wa);
        [
            (gt[0] - a[0]) / diag,
            (gt[1] - a[1]) / diag,
            (gt[2] - a[2]) / ha,
            (gt[3].max(1e-5) / la).ln(),
            (gt[4].max(1e-5) / wa).ln(),
            (gt[5].max(1e-5) / ha).ln(),
            gt[6] - a[6],
        ]
    }

    /// The inverse of [`Self::encode`] (the yaw is `yaw_a + residual`, not yet direction-corrected).
    #[must_use]
    pub fn decode(&self, r: &[f32; 7], anchor: &AnchorBox) -> AnchorBox {
        let a = anchor;
        let la = a[3].max(1e-5);
        let wa = a[4].max(1e-5);
        let ha = a[5].max(1e-5);
        let diag = la.hypot(wa);
        [
            r[0] * diag + a[0],
            r[1] * diag + a[1],
            r[2] * ha + a[2],
            r[3].exp() * la,
            r[4].exp() * wa,
            r[5].exp() * ha,
            r[6] + a[6],
        ]
    }

    /// Period of one direction bin, radians.
    #[must_use]
    pub fn dir_period(&self) -> f32 {
        TAU / self.num_dir_bins.max(1) as f32
    }

    /// The direction bin of a ground-truth heading (OpenPCDet `get_direction_target`).
    #[must_use]
    pub fn dir_target(&self, yaw_rad: f32) -> usize {
        let rot = limit_period(yaw_rad - self.dir_offset_rad, 0.0, TAU);
        let bin = (rot / self.dir_period()).floor();
        (bin.max(0.0) as usize).min(self.num_dir_bins.max(1) - 1)
    }

    /// The heading of a decoded box given its predicted direction bin (OpenPCDet `generate_predicted_boxes`).
    #[must_use]
    pub fn apply_direction(&self, yaw_rad: f32, dir_bin: usize) -> f32 {
        let period = self.dir_period();
        let dir_rot = limit_period(yaw_rad - self.dir_offset_rad, self.dir_limit_offset, period);
        dir_rot + self.dir_offset_rad + period * dir_bin as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn encode_decode_round_trip(
            gx in -50.0f32..50.0, gy in -40.0f32..40.0, gz in -3.0f32..1.0,
            l in 0.3f32..12.0, w in 0.3f32..4.0, h in 0.3f32..4.0, yaw in -3.2f32..3.2,
            ax in -50.0f32..50.0, ay in -40.0f32..40.0, ayaw in 0.0f32..1.6,
        ) {
            let c = BoxCoder::default();
            let gt = [gx, gy, gz, l, w, h, yaw];
            let anchor = [ax, ay, -1.0, 3.9, 1.6, 1.56, ayaw];
            let back = c.decode(&c.encode(&gt, &anchor), &anchor);
            for i in 0..7 {
                let tol = 1e-4 * (1.0 + gt[i].abs());
                prop_assert!((back[i] - gt[i]).abs() <= tol, "component {}: {} vs {}", i, back[i], gt[i]);
            }
        }

        #[test]
        fn direction_bin_recovers_the_heading(yaw in -3.1f32..3.1, flip in proptest::bool::ANY) {
            // The regression only knows the heading modulo pi (sine-difference loss); the bin restores it.
            let c = BoxCoder::default();
            let regressed = if flip { yaw + std::f32::consts::PI } else { yaw };
            let out = c.apply_direction(regressed, c.dir_target(yaw));
            let d = limit_period(out - yaw, 0.5, TAU);
            prop_assert!(d.abs() < 1e-4, "yaw {} -> {}", yaw, out);
        }
    }

    #[test]
    fn zero_residual_is_the_anchor() {
        let c = BoxCoder::default();
        let a = [10.0, 2.0, -1.0, 3.9, 1.6, 1.56, 1.57];
        assert_eq!(c.encode(&a, &a), [0.0; 7]);
        assert_eq!(c.decode(&[0.0; 7], &a), a);
        assert_eq!(c.dir_target(0.0), 1); // 0 - pi/4 wraps to 7pi/4: second bin
        assert_eq!(c.dir_target(1.0), 0);
    }
}
