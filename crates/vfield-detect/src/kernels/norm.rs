//! Batch norm + ReLU on burn-flex as one operation per pass with a hand-written backward (batch or running
//! statistics); `relu(BatchNorm::forward)` elsewhere. The derivation: docs/METHOD.md, "vfield-detect's burn-flex
//! kernels".

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, AutodiffBackend, Backend, Dispatch, Flex, TensorMetadata, backend_extension};
use burn::nn::BatchNorm;
use burn::prelude::*;
use burn::tensor::DType;
use burn::tensor::activation::relu;
use rayon::prelude::*;

use crate::kernels::tensor::{f32_tensor, on_flex, with_values};

/// Batch norm + ReLU as backend operations: burn-flex only.
#[backend_extension(Flex, Autodiff)]
pub trait BatchNormRelu: Backend {
    /// `x` `[B, C, ...]` normalised with its own per-channel statistics, scaled by `gamma`, shifted by `beta`
    /// and rectified: `(output, mean, biased variance)`, the statistics as `[C]`.
    fn batch_norm_relu_train(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        epsilon: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);

    /// `max(0, x scale + shift)` with `scale`, `shift` `[C]` broadcast over `x` `[B, C, ...]`.
    fn scale_shift_relu(x: FloatTensor<Self>, scale: FloatTensor<Self>, shift: FloatTensor<Self>) -> FloatTensor<Self>;
}

/// Values per parallel task, at least.
const TASK_VALUES: usize = 16 * 1024;

/// `[B, C, S]`: batch, channels, values per channel and frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Layout3 {
    b: usize,
    c: usize,
    s: usize,
}

impl Layout3 {
    fn of(x: &FlexTensor) -> Self {
        let shape = x.shape();
        let (b, c) = (shape[0], shape[1]);
        let s = shape.num_elements().checked_div(b * c).unwrap_or(0);
        Self { b, c, s }
    }

    /// Values per channel over the batch.
    fn per_channel(&self) -> usize {
        self.b * self.s
    }

    /// The fewest channels per parallel task, so that a task has some 16k values (small maps stay on one
    /// thread instead of paying rayon's overhead per channel).
    fn channels_per_task(&self) -> usize {
        (TASK_VALUES / self.per_channel().max(1)).max(1)
    }

    /// The fewest planes per parallel task, likewise.
    fn planes_per_task(&self) -> usize {
        (TASK_VALUES / self.s.max(1)).max(1)
    }

    /// The planes `[S]` of channel `ch`, one per frame.
    fn planes<'a>(&self, x: &'a [f32], ch: usize) -> impl Iterator<Item = &'a [f32]> {
        (0..self.b).map(move |bi| &x[(bi * self.c + ch) * self.s..][..self.s])
    }
}

/// `sum f(v)` over `values` in f64, with f32 lanes over short runs (so the loop vectorises and the total stays
/// accurate for a quarter million values).
fn sum_f64(values: &[f32], f: impl Fn(f32) -> f32) -> f64 {
    const LANES: usize = 16;
    let mut total = 0.0f64;
    for block in values.chunks(4096) {
        let mut acc = [0.0f32; LANES];
        let mut chunks = block.chunks_exact(LANES);
        for chunk in &mut chunks {
            for (a, &v) in acc.iter_mut().zip(chunk) {
                *a += f(v);
            }
        }
        let tail: f32 = chunks.remainder().iter().map(|&v| f(v)).sum();
        total += acc.iter().map(|&a| f64::from(a)).sum::<f64>() + f64::from(tail);
    }
    total
}

/// Per-channel batch mean and biased variance (two passes).
fn statistics(x: &[f32], l: Layout3) -> (Vec<f32>, Vec<f32>) {
    let n = l.per_channel() as f64;
    (0..l.c)
        .into_par_iter()
        .with_min_len(l.channels_per_task())
        .map(|ch| {
            let mean = l.planes(x, ch).map(|p| sum_f64(p, |v| v)).sum::<f64>() / n;
            let m = mean as f32;
            let var = l.planes(x, ch).map(|p| sum_f64(p, |v| (v - m) * (v - m))).sum::<f64>() / n;
            (mean as f32, var as f32)
        })
        .unzip()
}

/// Per channel `c`: `x` centred, scaled and offset. `center` is the batch mean in training mode (so a large mean
/// does not cancel against the offset) and zero with running statistics.
#[derive(Clone, Copy, Debug)]
struct Affine<'a> {
    center: &'a [f32],
    scale: &'a [f32],
    offset: &'a [f32],
}

impl Affine<'_> {
    /// The channel's `(center, scale, offset)`.
    fn of(&self, c: usize) -> (f32, f32, f32) {
        (self.center[c], self.scale[c], self.offset[c])
    }
}

/// `max(0, (x - center_c) scale_c + offset_c)`, one plane per task.
fn affine_relu_values(x: &[f32], l: Layout3, a: Affine<'_>) -> Vec<f32> {
    let mut y = vec![0.0f32; x.len()];
    y.par_chunks_mut(l.s).zip(x.par_chunks(l.s)).enumerate().with_min_len(l.planes_per_task()).for_each(
        |(plane, (y, x))| {
            let (m, s, t) = a.of(plane % l.c);
            for (y, &v) in y.iter_mut().zip(x) {
                *y = ((v - m) * s + t).max(0.0);
            }
        },
    );
    y
}

/// `max(0, x scale_c + shift_c)` (running statistics folded into the affine).
fn scale_shift_relu_values(x: &[f32], l: Layout3, scale: &[f32], shift: &[f32]) -> Vec<f32> {
    let zero = vec![0.0; l.c];
    affine_relu_values(x, l, Affine { center: &zero, scale, offset: shift })
}

/// Per channel: `sum dz` and `sum dz (x - center)` with `dz = dy [(x - center) scale + offset > 0]`, the mask of
/// [`affine_relu_values`].
fn masked_sums(x: &[f32], dy: &[f32], l: Layout3, a: Affine<'_>) -> (Vec<f32>, Vec<f32>) {
    (0..l.c)
        .into_par_iter()
        .with_min_len(l.channels_per_task())
        .map(|ch| {
            let (m, s, t) = a.of(ch);
            let (mut sum_dz, mut sum_dzx) = (0.0f64, 0.0f64);
            for (xp, dp) in l.planes(x, ch).zip(l.planes(dy, ch)) {
                for (xc, dc) in xp.chunks(4096).zip(dp.chunks(4096)) {
                    let (mut a, mut b) = (0.0f32, 0.0f32);
                    for (&v, &d) in xc.iter().zip(dc) {
                        let dz = if (v - m) * s + t > 0.0 { d } else { 0.0 };
                        a += dz;
                        b += dz * (v - m);
                    }
                    sum_dz += f64::from(a);
                    sum_dzx += f64::from(b);
                }
            }
            (sum_dz as f32, sum_dzx as f32)
        })
        .unzip()
}

/// `dx = channel(c)(x, dy)` element by element, one plane per task (`channel` sets up each plane's constants).
fn input_grad<G: Fn(f32, f32) -> f32>(
    x: &[f32],
    dy: &[f32],
    l: Layout3,
    channel: impl Fn(usize) -> G + Sync,
) -> Vec<f32> {
    let mut dx = vec![0.0f32; x.len()];
    dx.par_chunks_mut(l.s)
        .zip(x.par_chunks(l.s).zip(dy.par_chunks(l.s)))
        .enumerate()
        .with_min_len(l.planes_per_task())
        .for_each(|(plane, (dx, (xp, dp)))| {
            let g = channel(plane % l.c);
            for ((out, &v), &d) in dx.iter_mut().zip(xp).zip(dp) {
                *out = g(v, d);
            }
        });
    dx
}

/// The statistics and folded affine of one training-mode pass.
#[derive(Clone, Debug)]
struct TrainState {
    mean: Vec<f32>,
    inv_std: Vec<f32>,
    /// `gamma / sqrt(var + eps)`.
    scale: Vec<f32>,
    beta: Vec<f32>,
}

impl TrainState {
    fn affine(&self) -> Affine<'_> {
        Affine { center: &self.mean, scale: &self.scale, offset: &self.beta }
    }
}

fn train_forward(
    x: &FlexTensor,
    gamma: &FlexTensor,
    beta: &FlexTensor,
    epsilon: f64,
) -> (FlexTensor, FlexTensor, FlexTensor, TrainState) {
    let l = Layout3::of(x);
    let (gamma, beta) = (with_values(gamma, <[f32]>::to_vec), with_values(beta, <[f32]>::to_vec));
    let (mean, var, y, st) = with_values(x, |xv| {
        let (mean, var) = statistics(xv, l);
        let inv_std: Vec<f32> = var.iter().map(|&v| (f64::from(v) + epsilon).sqrt().recip() as f32).collect();
        let scale: Vec<f32> = gamma.iter().zip(&inv_std).map(|(g, i)| g * i).collect();
        let st = TrainState { mean: mean.clone(), inv_std, scale, beta };
        let y = affine_relu_values(xv, l, st.affine());
        (mean, var, y, st)
    });
    (f32_tensor(y, x.shape()), f32_tensor(mean, [l.c]), f32_tensor(var, [l.c]), st)
}

/// The input, gamma and beta gradients of a training-mode pass.
fn train_backward(x: &FlexTensor, dy: &FlexTensor, st: &TrainState) -> (FlexTensor, FlexTensor, FlexTensor) {
    let l = Layout3::of(x);
    let n = l.per_channel() as f32;
    with_values(x, |xv| {
        with_values(dy, |dv| {
            let (sum_dz, sum_dz_centred) = masked_sums(xv, dv, l, st.affine());
            // sum dz xhat = sum dz (x - mean) inv_std
            let dgamma: Vec<f32> = sum_dz_centred.iter().zip(&st.inv_std).map(|(d, i)| d * i).collect();
            let dx = input_grad(xv, dv, l, |c| {
                let ((m, s, t), i) = (st.affine().of(c), st.inv_std[c]);
                let (mean_dz, mean_dzxhat) = (sum_dz[c] / n, dgamma[c] / n);
                move |v, d| {
                    let dz = if (v - m) * s + t > 0.0 { d } else { 0.0 };
                    s * (dz - mean_dz - (v - m) * i * mean_dzxhat)
                }
            });
            (f32_tensor(dx, x.shape()), f32_tensor(dgamma, [l.c]), f32_tensor(sum_dz, [l.c]))
        })
    })
}

/// `max(0, x scale + shift)` with the scale and shift as read (the state of its backward pass).
fn scale_shift_forward(x: &FlexTensor, scale: &FlexTensor, shift: &FlexTensor) -> (FlexTensor, Vec<f32>, Vec<f32>) {
    let l = Layout3::of(x);
    let (scale, shift) = (with_values(scale, <[f32]>::to_vec), with_values(shift, <[f32]>::to_vec));
    let y = f32_tensor(with_values(x, |xv| scale_shift_relu_values(xv, l, &scale, &shift)), x.shape());
    (y, scale, shift)
}

/// The gradients of `max(0, x s + t)` (`scale_shift_relu`) with respect to the input and, when `params` (a
/// parameter is tracked: not so in a frozen network, whose scale and shift come from running statistics), the
/// scale and the shift; without them the pass over the input for their sums is skipped.
fn scale_shift_backward(
    x: &FlexTensor,
    dy: &FlexTensor,
    scale: &[f32],
    shift: &[f32],
    params: bool,
) -> (FlexTensor, Option<(FlexTensor, FlexTensor)>) {
    let l = Layout3::of(x);
    with_values(x, |xv| {
        with_values(dy, |dv| {
            let zero = vec![0.0; l.c];
            let a = Affine { center: &zero, scale, offset: shift };
            let sums = params.then(|| {
                let (sum_dz, sum_dzx) = masked_sums(xv, dv, l, a);
                (f32_tensor(sum_dzx, [l.c]), f32_tensor(sum_dz, [l.c]))
            });
            let dx = input_grad(xv, dv, l, |c| {
                let (m, s, t) = a.of(c);
                move |v, d| if (v - m) * s + t > 0.0 { d * s } else { 0.0 }
            });
            (f32_tensor(dx, x.shape()), sums)
        })
    })
}

impl BatchNormRelu for Flex {
    fn batch_norm_relu_train(
        x: FlexTensor,
        gamma: FlexTensor,
        beta: FlexTensor,
        epsilon: f64,
    ) -> (FlexTensor, FlexTensor, FlexTensor) {
        let (y, mean, var, _) = train_forward(&x, &gamma, &beta, epsilon);
        (y, mean, var)
    }

    fn scale_shift_relu(x: FlexTensor, scale: FlexTensor, shift: FlexTensor) -> FlexTensor {
        scale_shift_forward(&x, &scale, &shift).0
    }
}

impl<C: CheckpointStrategy> BatchNormRelu for Autodiff<Flex, C> {
    fn batch_norm_relu_train(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        epsilon: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        #[derive(Debug)]
        struct TrainBackward;

        impl Backward<Flex, 3> for TrainBackward {
            /// The input (contiguous) and the pass's statistics.
            type State = (FlexTensor, TrainState);

            fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
                let [node_x, node_gamma, node_beta] = ops.parents;
                let dy = grads.consume::<Flex>(&ops.node);
                let (x, st) = ops.state;
                let (dx, dgamma, dbeta) = train_backward(&x, &dy, &st);
                for (node, grad) in [(node_x, dx), (node_gamma, dgamma), (node_beta, dbeta)] {
                    if let Some(node) = node {
                        grads.register::<Flex>(node.id, grad);
                    }
                }
            }
        }

        let x_in = x.primitive().to_contiguous();
        let (y, mean, var, st) = train_forward(&x_in, gamma.primitive(), beta.primitive(), epsilon);
        let y = match TrainBackward.prepare::<C>([x.node(), gamma.node(), beta.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => prep.finish((x_in, st), y),
            OpsKind::UnTracked(prep) => prep.finish(y),
        };
        (y, Self::from_inner(mean), Self::from_inner(var))
    }

    fn scale_shift_relu(x: FloatTensor<Self>, scale: FloatTensor<Self>, shift: FloatTensor<Self>) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct ScaleShiftBackward;

        impl Backward<Flex, 3> for ScaleShiftBackward {
            /// The input (contiguous), the scale and the shift.
            type State = (FlexTensor, Vec<f32>, Vec<f32>);

            fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
                let [node_x, node_scale, node_shift] = ops.parents;
                let dy = grads.consume::<Flex>(&ops.node);
                let (x, scale, shift) = ops.state;
                let params = node_scale.is_some() || node_shift.is_some();
                let (dx, sums) = scale_shift_backward(&x, &dy, &scale, &shift, params);
                if let Some(node) = node_x {
                    grads.register::<Flex>(node.id, dx);
                }
                if let Some((dscale, dshift)) = sums {
                    for (node, grad) in [(node_scale, dscale), (node_shift, dshift)] {
                        if let Some(node) = node {
                            grads.register::<Flex>(node.id, grad);
                        }
                    }
                }
            }
        }

        let x_in = x.primitive().to_contiguous();
        let (y, scale_v, shift_v) = scale_shift_forward(&x_in, scale.primitive(), shift.primitive());
        match ScaleShiftBackward.prepare::<C>([x.node(), scale.node(), shift.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => prep.finish((x_in, scale_v, shift_v), y),
            OpsKind::UnTracked(prep) => prep.finish(y),
        }
    }
}

/// Folds one training pass's batch mean and biased variance (`[C]`) into `norm`'s running statistics by burn's
/// rule, `running = (1 - momentum) running + momentum batch` (as `BatchNorm::forward` does in training mode).
pub(crate) fn record_batch_statistics(norm: &BatchNorm, mean: Tensor<1>, var: Tensor<1>) {
    let device = mean.device();
    let m = norm.momentum;
    let running_mean = norm.running_mean.value_sync().to_device(&device);
    let running_var = norm.running_var.value_sync().to_device(&device);
    norm.running_mean.update(running_mean.mul_scalar(1.0 - m).add(mean.detach().mul_scalar(m)).detach());
    norm.running_var.update(running_var.mul_scalar(1.0 - m).add(var.detach().mul_scalar(m)).detach());
}

/// `relu(norm.forward(x))` for `x` `[B, C, ...]`, through [`BatchNormRelu`] where it applies: burn-flex, f32, the
/// layer's channel count, no empty dimension. Training mode (an autodiff device and a layer not frozen) uses and
/// records the batch statistics as `BatchNorm::forward` does.
#[must_use]
pub fn batch_norm_relu<const D: usize>(norm: &BatchNorm, x: Tensor<D>) -> Tensor<D> {
    let dims = x.dims();
    let [features] = norm.gamma.dims();
    let device = x.device();
    let fused = D >= 2
        && dims[1] == features
        && dims.iter().all(|&d| d > 0)
        && x.dtype() == DType::F32
        && norm.gamma.val().dtype() == DType::F32
        && on_flex(&device);
    if !fused {
        return relu(norm.forward(x));
    }
    if device.is_autodiff() && norm.training.is_enabled() {
        let (y, mean, var) = <Dispatch as BatchNormRelu>::batch_norm_relu_train(
            x.into_dispatch(),
            norm.gamma.val().into_dispatch(),
            norm.beta.val().into_dispatch(),
            norm.epsilon,
        );
        record_batch_statistics(norm, Tensor::from_dispatch(mean), Tensor::from_dispatch(var));
        Tensor::from_dispatch(y)
    } else {
        let mean = norm.running_mean.value().to_device(&device);
        let var = norm.running_var.value().to_device(&device);
        let scale = var.add_scalar(norm.epsilon).sqrt().recip() * norm.gamma.val();
        let shift = norm.beta.val() - mean * scale.clone();
        Tensor::from_dispatch(<Dispatch as BatchNormRelu>::scale_shift_relu(
            x.into_dispatch(),
            scale.into_dispatch(),
            shift.into_dispatch(),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::Param;
    use burn::nn::BatchNormConfig;
    use burn::tensor::Distribution;

    use crate::kernels::tensor::testing::{values, worst};

    fn check(label: &str, a: &[f32], b: &[f32], tol: f32) {
        let e = worst(a, b);
        assert!(e < tol, "{label}: off by {e}");
    }

    /// A layer with non-trivial affine parameters and running statistics.
    fn layer(c: usize, device: &Device) -> BatchNorm {
        let mut norm = BatchNormConfig::new(c).with_epsilon(1e-3).with_momentum(0.01).init(device);
        let k = Tensor::<1, Int>::arange(0..c as i64, device).float();
        let (g, b) = (k.clone().mul_scalar(0.9).sin().add_scalar(0.2), k.clone().mul_scalar(0.7).cos().mul_scalar(0.5));
        // Fresh leaves: a mapped parameter is an intermediate tensor, whose gradient autodiff does not keep.
        norm.gamma = Param::from_tensor(g);
        norm.beta = Param::from_tensor(b);
        norm.running_mean.update(k.clone().mul_scalar(0.1));
        norm.running_var.update(k.mul_scalar(0.2).add_scalar(0.5));
        norm
    }

    /// A weighted sum, so every output has its own gradient.
    fn probe<const D: usize>(y: Tensor<D>) -> Tensor<1> {
        let device = y.device();
        let n = y.dims().iter().product::<usize>();
        let m = Tensor::<1, Int>::arange(0..n as i64, &device).float().mul_scalar(0.37).sin();
        (y.clone() * m.reshape(y.dims())).sum()
    }

    /// `batch_norm_relu` against `relu(BatchNorm::forward)` on `dims`: values, running statistics afterwards,
    /// and (on an autodiff device) the input, gamma and beta gradients.
    fn compare<const D: usize>(dims: [usize; D], device: &Device, training: bool) {
        let label = format!("{dims:?} training {training} autodiff {}", device.is_autodiff());
        let mut norm_ref = layer(dims[1], device);
        norm_ref.training = norm_ref.training.with_value(training);
        // Two layers with the same values (a clone would share the running-statistics state).
        let mut norm = layer(dims[1], device);
        norm.training = norm.training.with_value(training);
        let x = Tensor::<D>::random(dims, Distribution::Normal(0.3, 1.2), device);
        let (x_ref, x) =
            if device.is_autodiff() { (x.clone().require_grad(), x.require_grad()) } else { (x.clone(), x) };
        let y_ref = relu(norm_ref.forward(x_ref.clone()));
        let y = batch_norm_relu(&norm, x.clone());
        check(&format!("{label}: value"), &values(y.clone()), &values(y_ref.clone()), 1e-5);
        let rm = values(norm.running_mean.value());
        check(&format!("{label}: running mean"), &rm, &values(norm_ref.running_mean.value()), 1e-6);
        let rv = values(norm.running_var.value());
        check(&format!("{label}: running var"), &rv, &values(norm_ref.running_var.value()), 1e-6);
        if !device.is_autodiff() {
            return;
        }
        let (g_ref, g) = (probe(y_ref).backward(), probe(y).backward());
        let grad = |t: &Tensor<D>, g| values(t.grad(g).unwrap());
        check(&format!("{label}: input grad"), &grad(&x, &g), &grad(&x_ref, &g_ref), 1e-4);
        let (dg, dg_ref) = (values(norm.gamma.grad(&g).unwrap()), values(norm_ref.gamma.grad(&g_ref).unwrap()));
        check(&format!("{label}: gamma grad"), &dg, &dg_ref, 1e-4);
        let (db, db_ref) = (values(norm.beta.grad(&g).unwrap()), values(norm_ref.beta.grad(&g_ref).unwrap()));
        check(&format!("{label}: beta grad"), &db, &db_ref, 1e-4);
    }

    /// Training mode (batch statistics) for batch 1 and 2, ranks 4 and 3.
    #[test]
    fn training_mode_matches_burn() {
        let device = Device::flex().autodiff();
        device.seed(5);
        compare([2, 6, 5, 7], &device, true);
        compare([1, 4, 9, 3], &device, true);
        compare([3, 5, 11], &device, true);
    }

    /// Running statistics: a layer with training off on an autodiff device (gradients still reach the input,
    /// gamma and beta), and plain inference.
    #[test]
    fn running_statistics_match_burn() {
        let device = Device::flex().autodiff();
        device.seed(6);
        compare([2, 6, 5, 7], &device, false);
        compare([3, 5, 11], &device, false);
        let device = Device::flex();
        device.seed(7);
        compare([2, 6, 5, 7], &device, true);
        compare([1, 3, 4, 4], &device, false);
    }

    /// A frozen layer changes no running statistic and gives the input its gradient, as burn's does.
    #[test]
    fn frozen_layer_keeps_its_statistics() {
        use burn::module::Module;
        let device = Device::flex().autodiff();
        device.seed(8);
        let norm = layer(4, &device).freeze();
        let before = (values(norm.running_mean.value()), values(norm.running_var.value()));
        let x = Tensor::<4>::random([2, 4, 3, 5], Distribution::Normal(0.0, 1.0), &device).require_grad();
        let g = probe(batch_norm_relu(&norm, x.clone())).backward();
        assert_eq!(before, (values(norm.running_mean.value()), values(norm.running_var.value())));
        assert!(norm.gamma.grad(&g).is_none());
        // The input's gradient is burn's (the frozen backward skips the parameters' sums, not the input's).
        let x_ref = x.clone().detach().require_grad();
        let g_ref = probe(relu(norm.forward(x_ref.clone()))).backward();
        check("frozen: input grad", &values(x.grad(&g).unwrap()), &values(x_ref.grad(&g_ref).unwrap()), 1e-5);
    }
}
