//! The pillar feature net (Lang et al. 2019, OpenPCDet `PillarVFE`): the 9 point features gathered differentiably
//! from the point coordinates, then linear + batch norm + ReLU layers and a max over each pillar's points.

use burn::nn::{BatchNorm, BatchNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;

/// Point features per slot: `x, y, z, r`, offsets to the pillar's point mean `x_c, y_c, z_c`, offsets to the pillar
/// centre `x_p, y_p`.
pub const POINT_FEATURES: usize = 9;

/// One PFN layer.
#[derive(Module, Debug)]
pub struct PfnLayer {
    linear: Linear,
    norm: BatchNorm,
    last: bool,
}

impl PfnLayer {
    /// `[P, M, C_in]` -> `[P, C_out]` for the last layer, `[P, M, C_out]` (point features with the pillar maximum
    /// appended) otherwise.
    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let [p, m, c] = x.dims();
        let y = self.linear.forward(x.reshape([p * m, c]));
        let cout = y.dims()[1];
        let y = relu(self.norm.forward(y)).reshape([p, m, cout]);
        let y_max = y.clone().max_dim(1);
        if self.last { y_max } else { Tensor::cat(vec![y, y_max.repeat_dim(1, m)], 2) }
    }

    /// The pillar features `[P, C]` from the compact form: linear (no bias) on the kept points, batch norm whose
    /// statistics count the `P * M - N_u` padded slots as the zero rows they are in the padded form, ReLU, and
    /// the maximum over each pillar's points and, when the pillar has padded slots, the padded slots' common
    /// value `relu(BN(0))`. The maximum is a gather at indices found on the host, so its gradient goes to the
    /// winning point (or to the padded value) as `max_dim`'s does. Training-mode batch norm updates the running
    /// statistics as `BatchNorm` does (biased variance, `momentum`).
    ///
    /// # Errors
    /// [`crate::DetectError::Readback`] when the activations cannot be read back for the maximum.
    pub fn forward_compact(&self, features: Tensor<2>, c: &CompactPillars) -> Result<Tensor<2>, crate::DetectError> {
        let layer = self;
        let device = features.device();
        let n = features.dims()[0];
        let p = c.len();
        let y = layer.linear.forward(features);
        let ch = y.dims()[1];
        let norm = &layer.norm;
        let (mean, var) = if device.is_autodiff() && norm.training.is_enabled() {
            let slots = (p * c.max_points).max(1) as f64;
            let mean = y.clone().sum_dim(0).div_scalar(slots);
            let centred = y.clone() - mean.clone();
            // Padded slots are zero rows: each adds mean^2 to the sum of squared deviations.
            let pad_sq = mean.clone().powi_scalar(2).mul_scalar(slots - n as f64);
            let var = (centred.powi_scalar(2).sum_dim(0) + pad_sq).div_scalar(slots);
            crate::kernels::norm::record_batch_statistics(norm, mean.clone().reshape([ch]), var.clone().reshape([ch]));
            (mean, var)
        } else {
            let rm = norm.running_mean.value().to_device(&device).reshape([1, ch]);
            let rv = norm.running_var.value().to_device(&device).reshape([1, ch]);
            (rm, rv)
        };
        let scale = var.add_scalar(norm.epsilon).sqrt().recip() * norm.gamma.val().reshape([1, ch]);
        let beta = norm.beta.val().reshape([1, ch]);
        let act = relu((y - mean.clone()) * scale.clone() + beta.clone());
        let pad = relu(beta - mean * scale);
        let idx = pillar_argmax(&act, &pad, c)?;
        let table = Tensor::cat(vec![act, pad], 0);
        let idx = Tensor::<2, Int>::from_data(TensorData::new(idx, [p, ch]), &device);
        Ok(table.gather(0, idx))
    }
}

/// The pillars of a batch in compact form: one row per point kept in a pillar (no padding), grouped by pillar.
///
/// A single-layer PFN on this form gives the same pillar features and the same gradients as on the padded
/// `[P, M, 9]` form (see [`PfnLayer::forward_compact`]), at the cost of the real points instead of
/// `P * M` slots (on the small profile about 2.5 points per pillar against 20 slots).
#[derive(Debug, Clone)]
pub struct CompactPillars {
    /// `[N_u]` row of each kept point in the batch's `[N + 1, 4]` point tensor.
    pub rows: Tensor<1, Int>,
    /// `[N_u]` pillar of each kept point.
    pub pillar_of: Tensor<1, Int>,
    /// `[N_u, 2]` centre of each kept point's pillar.
    pub centers: Tensor<2>,
    /// `[P, 1]` points per pillar (at least 1).
    pub counts: Tensor<2>,
    /// First row of each pillar, and one past the last row at the end (`P + 1` entries).
    pub starts: Vec<usize>,
    /// Slots per pillar (`M`): a pillar with fewer points has padded slots, which take part in the batch-norm
    /// statistics and in the pillar maximum exactly as in the padded form.
    pub max_points: usize,
}

impl CompactPillars {
    /// Number of pillars.
    #[must_use]
    pub fn len(&self) -> usize {
        self.starts.len().saturating_sub(1)
    }

    /// Whether there are no pillars.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The decorated features of the kept points, `[N_u, 9]`: as [`decorate`] without the empty slots. The pillar
/// means are an indexed add (exact gradients), so gradients reach the coordinates as in the padded form.
#[must_use]
pub fn decorate_compact(points: Tensor<2>, c: &CompactPillars) -> Tensor<2> {
    let n = c.rows.dims()[0];
    let p = c.len();
    let device = points.device();
    let gathered = points.select(0, c.rows.clone());
    let xyz = gathered.clone().slice([0..n, 0..3]);
    let sums = Tensor::<2>::zeros([p, 3], &device).select_assign(
        0,
        c.pillar_of.clone(),
        xyz.clone(),
        burn::tensor::IndexingUpdateOp::Add,
    );
    let mean = sums / c.counts.clone();
    let f_cluster = xyz.clone() - mean.select(0, c.pillar_of.clone());
    let f_center = xyz.slice([0..n, 0..2]) - c.centers.clone();
    Tensor::cat(vec![gathered, f_cluster, f_center], 1)
}

/// The stack of PFN layers.
#[derive(Module, Debug)]
pub struct PillarFeatureNet {
    layers: Vec<PfnLayer>,
}

impl PillarFeatureNet {
    /// Layers with the given output channels (OpenPCDet `NUM_FILTERS`).
    #[must_use]
    pub fn new(channels: &[usize], bn_eps: f64, bn_momentum: f64, device: &Device) -> Self {
        let mut layers = Vec::new();
        let mut cin = POINT_FEATURES;
        for (i, &c) in channels.iter().enumerate() {
            let last = i + 1 == channels.len();
            // Non-final layers output half their channels and append the pillar maximum (OpenPCDet `PFNLayer`).
            let cout = if last { c } else { (c / 2).max(1) };
            layers.push(PfnLayer {
                linear: LinearConfig::new(cin, cout).with_bias(false).init(device),
                norm: BatchNormConfig::new(cout).with_epsilon(bn_eps).with_momentum(bn_momentum).init(device),
                last,
            });
            cin = if last { c } else { 2 * cout };
        }
        Self { layers }
    }

    /// The batch norms, in layer order.
    pub(crate) fn batch_norms_mut(&mut self) -> impl Iterator<Item = &mut BatchNorm> {
        self.layers.iter_mut().map(|l| &mut l.norm)
    }

    /// Output channels.
    #[must_use]
    pub fn out_channels(&self) -> usize {
        self.layers.last().map_or(0, |l| l.linear.weight.dims()[1])
    }

    /// The one layer of a single-layer PFN, whose [`PfnLayer::forward_compact`] applies (every shipped profile
    /// and OpenPCDet's KITTI config; a non-final layer feeds the pillar maximum back to every slot, padded ones
    /// included, which the compact form does not have); `None` for a multi-layer PFN.
    #[must_use]
    pub fn compact_layer(&self) -> Option<&PfnLayer> {
        match self.layers.as_slice() {
            [one] => Some(one),
            _ => None,
        }
    }

    /// `[P, M, 9]` decorated point features -> `[P, C]`.
    #[must_use]
    pub fn forward(&self, features: Tensor<3>) -> Tensor<2> {
        let mut x = features;
        for l in &self.layers {
            x = l.forward(x);
        }
        let [p, _, c] = x.dims();
        x.reshape([p, c])
    }
}

/// The decorated features of every slot, `[P, M, 9]`, zero in empty slots.
///
/// `points` is `[N + 1, 4]` (the last row a dummy that empty slots point at), `slots` `[P * M]` indices into it,
/// `mask` `[P, M, 1]` (1 for used slots), `counts` `[P, 1, 1]` (points per pillar, at least 1), `centers` `[P, 1, 2]`.
/// Everything is built from `points` by differentiable gathers, so gradients reach the coordinates.
#[must_use]
pub fn decorate(
    points: Tensor<2>,
    slots: Tensor<1, Int>,
    mask: Tensor<3>,
    counts: Tensor<3>,
    centers: Tensor<3>,
) -> Tensor<3> {
    let [p, m, _] = mask.dims();
    let gathered = points.select(0, slots).reshape([p, m, 4]) * mask.clone();
    let xyz = gathered.clone().slice([0..p, 0..m, 0..3]);
    let mean = xyz.clone().sum_dim(1) / counts;
    let f_cluster = xyz.clone() - mean;
    let f_center = xyz.slice([0..p, 0..m, 0..2]) - centers;
    Tensor::cat(vec![gathered, f_cluster, f_center], 2) * mask
}

/// Row of the maximum of each pillar and channel in `cat([act, pad])`: the first kept point with the largest
/// value, or the padded row (`N_u`) when the pillar has padded slots and their value is strictly larger.
fn pillar_argmax(act: &Tensor<2>, pad: &Tensor<2>, c: &CompactPillars) -> Result<Vec<i64>, crate::DetectError> {
    let read = |t: &Tensor<2>| crate::DetectError::read("pillar activations", t.clone().detach());
    let [n, ch] = act.dims();
    let a = read(act)?;
    let padv = read(pad)?;
    let p = c.len();
    let mut idx = vec![n as i64; p * ch];
    for (pid, w) in c.starts.windows(2).enumerate() {
        let (lo, hi) = (w[0], w[1]);
        let has_pad = hi - lo < c.max_points;
        let out = &mut idx[pid * ch..(pid + 1) * ch];
        for (k, o) in out.iter_mut().enumerate() {
            let mut best = f32::NEG_INFINITY;
            let mut row = n;
            for r in lo..hi {
                let v = a[r * ch + k];
                if v > best {
                    best = v;
                    row = r;
                }
            }
            if has_pad && padv[k] > best || row == n {
                row = n;
            }
            *o = row as i64;
        }
    }
    Ok(idx)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::voxel::{EMPTY_SLOT, PillarGrid};
    use vfield_geom::rng::SplitMix64;

    /// Both forms of a frame: `(padded slots, mask, counts, centres)` and the compact pillars.
    fn forms(
        pts: &[[f32; 4]],
        grid: &PillarGrid,
        device: &Device,
    ) -> ((Tensor<1, Int>, Tensor<3>, Tensor<3>, Tensor<3>), CompactPillars) {
        let pil = grid.voxelize(pts, 1000);
        let (m, n) = (grid.max_points, pts.len());
        let (mut slots, mut mask, mut counts, mut centers) = (vec![], vec![], vec![], vec![]);
        let (mut rows, mut pillar_of, mut cent_u, mut starts) = (vec![], vec![], vec![], vec![0usize]);
        for (pid, c) in pil.coords.iter().enumerate() {
            let ctr = grid.center(c[0], c[1]);
            for k in 0..m {
                let s = pil.slots[pid * m + k];
                slots.push(if s == EMPTY_SLOT { n as i64 } else { i64::from(s) });
                mask.push(if s == EMPTY_SLOT { 0.0f32 } else { 1.0 });
                if s != EMPTY_SLOT {
                    rows.push(i64::from(s));
                    pillar_of.push(pid as i64);
                    cent_u.extend_from_slice(&ctr);
                }
            }
            counts.push(pil.counts[pid].max(1) as f32);
            centers.extend_from_slice(&ctr);
            starts.push(rows.len());
        }
        let p = pil.len();
        let nu = rows.len();
        let dense = (
            Tensor::from_data(TensorData::new(slots, [p * m]), device),
            Tensor::from_data(TensorData::new(mask, [p, m, 1]), device),
            Tensor::from_data(TensorData::new(counts.clone(), [p, 1, 1]), device),
            Tensor::from_data(TensorData::new(centers, [p, 1, 2]), device),
        );
        let compact = CompactPillars {
            rows: Tensor::from_data(TensorData::new(rows, [nu]), device),
            pillar_of: Tensor::from_data(TensorData::new(pillar_of, [nu]), device),
            centers: Tensor::from_data(TensorData::new(cent_u, [nu, 2]), device),
            counts: Tensor::from_data(TensorData::new(counts, [p, 1]), device),
            starts,
            max_points: m,
        };
        (dense, compact)
    }

    fn vec2(t: Tensor<2>) -> Vec<f32> {
        t.into_data().convert::<f32>().try_into_vec::<f32>().unwrap()
    }

    fn assert_close(a: &[f32], b: &[f32], tol: f32, what: &str) {
        assert_eq!(a.len(), b.len(), "{what}: lengths");
        let worst = a.iter().zip(b).map(|(x, y)| (x - y).abs() / (1.0 + y.abs())).fold(0.0f32, f32::max);
        assert!(worst <= tol, "{what}: worst relative difference {worst}");
    }

    /// The compact single-layer PFN equals the padded one: pillar features, gradients with respect to the
    /// points and to the layer's weights, and the running statistics, in training and in inference mode.
    #[test]
    fn compact_form_equals_padded_form() {
        let device = Device::flex().autodiff();
        device.seed(9);
        let grid = PillarGrid {
            range_m: [0.0, -4.0, -3.0, 8.0, 4.0, 1.0],
            pillar_m: [0.5, 0.5],
            nx: 16,
            ny: 16,
            max_points: 6,
        };
        let mut rng = SplitMix64::new(4);
        // Clustered points so that some pillars are full (and drop points) and others hold one point.
        let mut pts = Vec::new();
        for c in 0..40 {
            let (cx, cy) = (rng.uniform(0.2, 7.8), rng.uniform(-3.8, 3.8));
            for _ in 0..(1 + c % 9) {
                let p = [
                    cx + rng.uniform(-0.3, 0.3),
                    cy + rng.uniform(-0.3, 0.3),
                    rng.uniform(-2.0, 0.5),
                    rng.uniform(0.0, 1.0),
                ];
                pts.push(p.map(|v| v as f32));
            }
        }
        let n = pts.len();
        let flat: Vec<f32> = pts.iter().flatten().copied().chain([0.0; 4]).collect();
        let (dense, compact) = forms(&pts, &grid, &device);
        let net = PillarFeatureNet::new(&[8], 1e-3, 0.1, &device);
        let twin = net.clone();
        let w = Tensor::<2>::random([compact.len(), 8], burn::tensor::Distribution::Normal(0.0, 1.0), &device);

        let points_a = Tensor::<2>::from_data(TensorData::new(flat.clone(), [n + 1, 4]), &device).require_grad();
        let out_a = net.forward(decorate(points_a.clone(), dense.0, dense.1, dense.2, dense.3));
        let grads_a = (out_a.clone() * w.clone()).sum().backward();

        let points_b = Tensor::<2>::from_data(TensorData::new(flat, [n + 1, 4]), &device).require_grad();
        let out_b = twin
            .compact_layer()
            .unwrap()
            .forward_compact(decorate_compact(points_b.clone(), &compact), &compact)
            .unwrap();
        let grads_b = (out_b.clone() * w).sum().backward();

        assert_close(&vec2(out_b), &vec2(out_a), 1e-5, "pillar features");
        let ga = vec2(points_a.grad(&grads_a).unwrap());
        let gb = vec2(points_b.grad(&grads_b).unwrap());
        assert!(ga.iter().any(|g| g.abs() > 1e-6), "the gradient must not vanish");
        assert_close(&gb, &ga, 1e-4, "point gradients");
        let (la, lb) = (&net.layers[0], &twin.layers[0]);
        let wa = la.linear.weight.grad(&grads_a).unwrap();
        let wb = lb.linear.weight.grad(&grads_b).unwrap();
        assert_close(&vec2(wb), &vec2(wa), 1e-4, "weight gradients");
        let stat = |t: Tensor<1>| t.into_data().convert::<f32>().try_into_vec::<f32>().unwrap();
        assert_close(&stat(lb.norm.running_mean.value()), &stat(la.norm.running_mean.value()), 1e-5, "running mean");
        assert_close(&stat(lb.norm.running_var.value()), &stat(la.norm.running_var.value()), 1e-5, "running var");

        // Inference mode (running statistics, no autodiff).
        let (plain_a, plain_b) = (net.valid(), twin.valid());
        let dev = Device::flex();
        let (dense, compact) = forms(&pts, &grid, &dev);
        let flat: Vec<f32> = pts.iter().flatten().copied().chain([0.0; 4]).collect();
        let pts_t = Tensor::<2>::from_data(TensorData::new(flat, [n + 1, 4]), &dev);
        let ia = plain_a.forward(decorate(pts_t.clone(), dense.0, dense.1, dense.2, dense.3));
        let ib = plain_b.compact_layer().unwrap().forward_compact(decorate_compact(pts_t, &compact), &compact).unwrap();
        assert_close(&vec2(ib), &vec2(ia), 1e-5, "inference features");
    }
}
