//! The backbone's upsampling (a transposed convolution whose kernel equals its stride: no overlap, no padding, no
//! bias) on burn-flex as one matrix product per pass on the NCHW buffers, with a hand-written backward pass; burn's
//! tensor operations elsewhere. Why and how: docs/METHOD.md, "vfield-detect's burn-flex kernels".
//!
//! With `W` the weight `[C, O k k]` (`ConvTranspose2d`'s `[C, O, k, k]`) and `x_b` a frame `[C, H W]`:
//!
//! - forward: `Z_b = W^T x_b` `[O k k, H W]`, then `y[b, o, h k + i, w k + j] = Z_b[(o k + i) k + j, h W + w]`
//!   (an interleave: every input cell owns a `k x k` block of the output);
//! - backward: `dZ_b` is the de-interleave of `dy`; `dx_b = W dZ_b`, `dW = sum_b x_b dZ_b^T`.
//!
//! The tensor-API version (a permute of `x` to channels-last, a matrix product and a permute back) left
//! channels-last views behind in both passes, each copied to row-major by the next operation: about 9 % of a
//! field-learning step on the small profile.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops};
use burn::backend::flex::FlexTensor;
use burn::backend::ops::FloatTensorOps;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Dispatch, Flex, TensorMetadata, backend_extension};
use burn::prelude::*;
use burn::tensor::{DType, Shape};
use rayon::prelude::*;

use crate::kernels::gemm::{Matrices, product};
use crate::kernels::linear::{LinearState, linear_backward, linear_forward};
use crate::kernels::tensor::{f32_tensor, with_values};

/// A transposed convolution with kernel = stride, no padding and no bias, as a backend operation: burn-flex only.
#[backend_extension(Flex, Autodiff)]
pub trait DenseUpsample: Backend {
    /// `x` `[B, C, H, W]`, `weight` `[C, O, k, k]` -> `[B, O, H k, W k]`.
    fn dense_upsample(x: FloatTensor<Self>, weight: FloatTensor<Self>) -> FloatTensor<Self>;
}

/// The sizes of one upsampling.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Geom {
    b: usize,
    cin: usize,
    h: usize,
    w: usize,
    cout: usize,
    k: usize,
}

impl Geom {
    fn new(x: &Shape, weight: &Shape) -> Self {
        Self { b: x[0], cin: x[1], h: x[2], w: x[3], cout: weight[1], k: weight[2] }
    }

    /// Rows of `Z`: `O k k`.
    fn rows(&self) -> usize {
        self.cout * self.k * self.k
    }

    /// Input cells per frame: `H W`.
    fn cells(&self) -> usize {
        self.h * self.w
    }

    /// One output plane: `H k x W k` values.
    fn plane(&self) -> usize {
        self.cells() * self.k * self.k
    }
}

/// `Z` `[B, O k k, H W]` -> `y` `[B, O, H k, W k]` (`to_output`), or back (`!to_output`); one output plane
/// (`k k` rows of `Z`) per rayon task either way.
fn interleave(src: &[f32], g: Geom, to_output: bool) -> Vec<f32> {
    let (k, wk, plane) = (g.k, g.w * g.k, g.plane());
    let mut dst = vec![0.0f32; src.len()];
    dst.par_chunks_mut(plane).zip(src.par_chunks(plane)).for_each(|(d, s)| {
        // `s` and `d` are the `k k` rows of `Z` of one (frame, output channel) and its output plane, either way.
        for i in 0..k {
            for j in 0..k {
                let z = (i * k + j) * g.cells();
                for hh in 0..g.h {
                    let row = (hh * k + i) * wk + j;
                    for ww in 0..g.w {
                        let (zi, yi) = (z + hh * g.w + ww, row + ww * k);
                        if to_output {
                            d[yi] = s[zi];
                        } else {
                            d[zi] = s[yi];
                        }
                    }
                }
            }
        }
    });
    dst
}

fn forward(x: &FlexTensor, weight: &FlexTensor, g: Geom) -> FlexTensor {
    let (m, n) = (g.rows(), g.cells());
    let z = with_values(weight, |w| {
        // One weight matrix, transposed, for every frame.
        let w_t = Matrices { batch: 0, ..Matrices::row_major(w, g.cin, m).t() };
        with_values(x, |x| product(g.b, m, g.cin, n, w_t, Matrices::row_major(x, g.cin, n)))
    });
    f32_tensor(interleave(&z, g, true), [g.b, g.cout, g.h * g.k, g.w * g.k])
}

/// `dZ` `[B, O k k, H W]` from `dy`.
fn output_grad(dy: &FlexTensor, g: Geom) -> Vec<f32> {
    with_values(dy, |dy| interleave(dy, g, false))
}

fn input_grad(weight: &FlexTensor, dz: &[f32], g: Geom) -> FlexTensor {
    let (m, n) = (g.rows(), g.cells());
    let dx = with_values(weight, |w| {
        let w = Matrices { batch: 0, ..Matrices::row_major(w, g.cin, m) };
        product(g.b, g.cin, m, n, w, Matrices::row_major(dz, m, n))
    });
    f32_tensor(dx, [g.b, g.cin, g.h, g.w])
}

fn weight_grad(x: &FlexTensor, dz: &[f32], g: Geom) -> FlexTensor {
    let (m, n) = (g.rows(), g.cells());
    let per_frame = with_values(x, |x| {
        product(g.b, g.cin, n, m, Matrices::row_major(x, g.cin, n), Matrices::row_major(dz, m, n).t())
    });
    let dw = Flex::float_sum_dim(f32_tensor(per_frame, [g.b, g.cin, m]), 0);
    Flex::float_reshape(dw, Shape::new([g.cin, g.cout, g.k, g.k]))
}

impl DenseUpsample for Flex {
    fn dense_upsample(x: FlexTensor, weight: FlexTensor) -> FlexTensor {
        forward(&x, &weight, Geom::new(&x.shape(), &weight.shape()))
    }
}

impl<C: CheckpointStrategy> DenseUpsample for Autodiff<Flex, C> {
    fn dense_upsample(x: FloatTensor<Self>, weight: FloatTensor<Self>) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct DenseUpsampleBackward;

        impl Backward<Flex, 2> for DenseUpsampleBackward {
            type State = LinearState<Geom>;

            fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
                let g = ops.state.2;
                linear_backward(
                    ops,
                    grads,
                    |dy| output_grad(&dy, g),
                    |dz, x| weight_grad(x, dz, g),
                    |dz, w| input_grad(w, dz, g),
                );
            }
        }

        let g = Geom::new(&x.primitive().shape(), &weight.primitive().shape());
        linear_forward::<C, _, _>(DenseUpsampleBackward, x, weight, g, |x, w| forward(x, w, g))
    }
}

/// `out[b, o, h k + i, w k + j] = sum_c x[b, c, h, w] weight[c, o, i, j]` (`x` `[B, C, H, W]`, `weight`
/// `[C, O, k, k]`) through [`DenseUpsample`] on burn-flex (f32, no empty dimension), and through burn's tensor
/// operations (one matrix product between two permutes) on every other device.
#[must_use]
pub fn dense_upsample(x: Tensor<4>, weight: Tensor<4>) -> Tensor<4> {
    let [b, cin, h, w] = x.dims();
    let [_, cout, k, _] = weight.dims();
    let fused = x.dims().iter().chain(&weight.dims()).all(|&d| d > 0)
        && x.dtype() == DType::F32
        && weight.dtype() == DType::F32
        && crate::kernels::tensor::on_flex(&x.device());
    if fused {
        return Tensor::from_dispatch(<Dispatch as DenseUpsample>::dense_upsample(
            x.into_dispatch(),
            weight.into_dispatch(),
        ));
    }
    let rows = x.permute([0, 2, 3, 1]).reshape([b * h * w, cin]);
    let y = rows.matmul(weight.reshape([cin, cout * k * k]));
    y.reshape([b, h, w, cout, k, k]).permute([0, 3, 1, 4, 2, 5]).reshape([b, cout, h * k, w * k])
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::conv::ConvTranspose2dConfig;
    use burn::tensor::Distribution;

    use crate::kernels::tensor::testing::{assert_matches_reference, probe, values, worst};

    /// Values and both gradients against `ConvTranspose2d::forward` under burn's own autodiff, for kernels
    /// (= strides) 1, 2 and 4, batches 1 and 3, odd and even sizes.
    #[test]
    fn dense_upsampling_matches_conv_transpose_values_and_gradients() {
        let device = Device::flex().autodiff();
        device.seed(5);
        for (k, b, h, w) in [(1, 2, 3, 4), (2, 1, 5, 3), (2, 3, 4, 4), (4, 2, 3, 5), (4, 1, 1, 1)] {
            let deconv = ConvTranspose2dConfig::new([6, 5], [k, k]).with_stride([k, k]).with_bias(false).init(&device);
            let x = Tensor::<4>::random([b, 6, h, w], Distribution::Normal(0.0, 1.0), &device).require_grad();
            let y_ref = deconv.forward(x.clone());
            let y = dense_upsample(x.clone(), deconv.weight.val());
            assert_eq!(y.dims(), [b, 5, h * k, w * k]);
            let case = format!("k {k} b {b} {h}x{w}");
            assert_matches_reference(&case, y, y_ref, &x, &deconv.weight.val(), probe);
        }
    }

    /// Without autodiff (inference) the same values, also from a channels-last view of the input; a frozen
    /// weight still gives the input its gradient, and gets none itself.
    #[test]
    fn dense_upsampling_without_autodiff_and_with_a_frozen_weight() {
        let device = Device::flex();
        device.seed(8);
        let deconv = ConvTranspose2dConfig::new([4, 3], [2, 2]).with_stride([2, 2]).with_bias(false).init(&device);
        let x = Tensor::<4>::random([2, 7, 5, 4], Distribution::Normal(0.0, 1.0), &device).permute([0, 3, 1, 2]);
        let e = worst(&values(dense_upsample(x.clone(), deconv.weight.val())), &values(deconv.forward(x)));
        assert!(e < 1e-5, "inference values off by {e}");

        let ad = Device::flex().autodiff();
        ad.seed(8);
        let deconv =
            ConvTranspose2dConfig::new([4, 3], [4, 4]).with_stride([4, 4]).with_bias(false).init(&ad).no_grad();
        let x = Tensor::<4>::random([2, 4, 3, 2], Distribution::Normal(0.0, 1.0), &ad).require_grad();
        let g_ref = deconv.forward(x.clone()).powf_scalar(2.0).sum().backward();
        let g = dense_upsample(x.clone(), deconv.weight.val()).powf_scalar(2.0).sum().backward();
        let e = worst(&values(x.grad(&g).unwrap()), &values(x.grad(&g_ref).unwrap()));
        assert!(e < 1e-5, "input gradient with a frozen weight off by {e}");
        assert!(deconv.weight.grad(&g).is_none(), "a frozen weight gets no gradient");
    }

    /// The interleave and its inverse are each other's inverse, and the output puts `Z`'s row `(o k + i) k + j`,
    /// column `h W + w` at `(o, h k + i, w k + j)`.
    #[test]
    fn interleave_places_every_value_once() {
        let g = Geom { b: 2, cin: 1, h: 3, w: 2, cout: 2, k: 2 };
        let z: Vec<f32> = (0..g.b * g.rows() * g.cells()).map(|v| v as f32).collect();
        let y = interleave(&z, g, true);
        assert_eq!(interleave(&y, g, false), z);
        let (hk, wk) = (g.h * g.k, g.w * g.k);
        for (b, o, hh, ww, i, j) in [(0, 0, 0, 0, 0, 0), (1, 1, 2, 1, 1, 0), (0, 1, 1, 0, 0, 1), (1, 0, 2, 1, 1, 1)] {
            let zi = (b * g.rows() + (o * g.k + i) * g.k + j) * g.cells() + hh * g.w + ww;
            let yi = ((b * g.cout + o) * hk + hh * g.k + i) * wk + ww * g.k + j;
            assert_eq!(y[yi], z[zi]);
        }
    }
}
