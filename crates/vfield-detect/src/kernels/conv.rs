//! The backbone's square convolutions on burn-flex as one im2col and one matrix product per pass (Winograd
//! F(2x2, 3x3) for the stride-1 3x3 ones), with a hand-written backward pass; burn's `Conv2d` elsewhere. Why and
//! how: docs/METHOD.md, "vfield-detect's burn-flex kernels".

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops};
use burn::backend::flex::FlexTensor;
use burn::backend::ops::FloatTensorOps;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Dispatch, Flex, TensorMetadata, backend_extension};
use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2d;
use burn::prelude::*;
use burn::tensor::{DType, Shape};
use rayon::prelude::*;

use crate::kernels::gemm::{Matrices, product};
use crate::kernels::linear::{LinearState, linear_backward, linear_forward};
use crate::kernels::tensor::{f32_tensor, on_flex, with_values};
use crate::kernels::winograd;

/// A square convolution without bias as a backend operation: burn-flex only.
#[backend_extension(Flex, Autodiff)]
pub trait DenseConv: Backend {
    /// `x` `[B, C, H, W]`, `weight` `[C_out, C, k, k]` -> `[B, C_out, Ho, Wo]`; `winograd` allows Winograd
    /// F(2x2, 3x3) where it applies (k 3, stride 1, padding 1), im2col otherwise.
    fn dense_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        stride: usize,
        padding: usize,
        winograd: bool,
    ) -> FloatTensor<Self>;
}

/// The sizes of one convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Geom {
    winograd: bool,
    b: usize,
    cin: usize,
    h: usize,
    w: usize,
    cout: usize,
    k: usize,
    s: usize,
    p: usize,
    ho: usize,
    wo: usize,
}

impl Geom {
    fn new(x: &Shape, weight: &Shape, s: usize, p: usize, winograd: bool) -> Self {
        let [b, cin, h, w] = [x[0], x[1], x[2], x[3]];
        let [cout, _, k, _] = [weight[0], weight[1], weight[2], weight[3]];
        let ho = (h + 2 * p - k) / s + 1;
        let wo = (w + 2 * p - k) / s + 1;
        Self { winograd, b, cin, h, w, cout, k, s, p, ho, wo }
    }

    /// The sizes for Winograd F(2x2, 3x3), where it is allowed and applies: k 3, stride 1, padding 1.
    fn winograd(&self) -> Option<winograd::Sizes> {
        (self.winograd && self.k == 3 && self.s == 1 && self.p == 1).then_some(winograd::Sizes {
            b: self.b,
            cin: self.cin,
            cout: self.cout,
            h: self.h,
            w: self.w,
        })
    }

    /// Rows of the column matrix: `C k k`.
    fn rows(&self) -> usize {
        self.cin * self.k * self.k
    }

    /// Columns of the column matrix: `Ho Wo`.
    fn cols(&self) -> usize {
        self.ho * self.wo
    }

    /// The output positions `o` whose input position `o s + kk - p` lies in `[0, n)`: `[lo, hi)` within
    /// `[0, n_out)`.
    fn valid(kk: usize, s: usize, p: usize, n: usize, n_out: usize) -> (usize, usize) {
        // o s + kk >= p  and  o s + kk < n + p
        let lo = p.saturating_sub(kk).div_ceil(s);
        let hi = if n + p > kk { (n + p - kk).div_ceil(s) } else { 0 };
        (lo.min(n_out), hi.min(n_out).max(lo.min(n_out)))
    }
}

/// `x` `[B, C, H, W]` (contiguous) -> columns `[B, C k k, Ho Wo]`.
fn im2col(x: &[f32], g: Geom) -> Vec<f32> {
    let (k, n) = (g.k, g.cols());
    let mut cols = vec![0.0f32; g.b * g.rows() * n];
    cols.par_chunks_mut(n).enumerate().for_each(|(r, row)| {
        let (bc, kh, kw) = (r / (k * k), (r / k) % k, r % k);
        let plane = &x[bc * g.h * g.w..(bc + 1) * g.h * g.w];
        let (oh0, oh1) = Geom::valid(kh, g.s, g.p, g.h, g.ho);
        let (ow0, ow1) = Geom::valid(kw, g.s, g.p, g.w, g.wo);
        for oh in oh0..oh1 {
            let src = &plane[(oh * g.s + kh - g.p) * g.w..][..g.w];
            let dst = &mut row[oh * g.wo..(oh + 1) * g.wo];
            if g.s == 1 {
                let iw0 = ow0 + kw - g.p;
                dst[ow0..ow1].copy_from_slice(&src[iw0..iw0 + (ow1 - ow0)]);
            } else {
                for (ow, d) in dst.iter_mut().enumerate().take(ow1).skip(ow0) {
                    *d = src[ow * g.s + kw - g.p];
                }
            }
        }
    });
    cols
}

/// Columns `[B, C k k, Ho Wo]` -> `x` `[B, C, H, W]`, summing the columns that share an input value.
fn col2im(cols: &[f32], g: Geom) -> Vec<f32> {
    let (k, n) = (g.k, g.cols());
    let mut x = vec![0.0f32; g.b * g.cin * g.h * g.w];
    x.par_chunks_mut(g.h * g.w).enumerate().for_each(|(bc, plane)| {
        for kh in 0..k {
            let (oh0, oh1) = Geom::valid(kh, g.s, g.p, g.h, g.ho);
            for kw in 0..k {
                let (ow0, ow1) = Geom::valid(kw, g.s, g.p, g.w, g.wo);
                let row = &cols[(bc * k * k + kh * k + kw) * n..][..n];
                for oh in oh0..oh1 {
                    let dst = &mut plane[(oh * g.s + kh - g.p) * g.w..][..g.w];
                    let src = &row[oh * g.wo..(oh + 1) * g.wo];
                    if g.s == 1 {
                        let iw0 = ow0 + kw - g.p;
                        for (d, v) in dst[iw0..iw0 + (ow1 - ow0)].iter_mut().zip(&src[ow0..ow1]) {
                            *d += v;
                        }
                    } else {
                        for (ow, v) in src.iter().enumerate().take(ow1).skip(ow0) {
                            dst[ow * g.s + kw - g.p] += v;
                        }
                    }
                }
            }
        }
    });
    x
}

fn columns(x: &FlexTensor, g: Geom) -> Vec<f32> {
    with_values(x, |x| im2col(x, g))
}

fn forward(x: &FlexTensor, weight: &FlexTensor, g: Geom) -> FlexTensor {
    if let Some(z) = g.winograd() {
        return winograd::forward(x, weight, z);
    }
    let (rows, n) = (g.rows(), g.cols());
    let cols = columns(x, g);
    let y = with_values(weight, |w| {
        // One weight matrix for every frame.
        let w = Matrices { batch: 0, ..Matrices::row_major(w, g.cout, rows) };
        product(g.b, g.cout, rows, n, w, Matrices::row_major(&cols, rows, n))
    });
    f32_tensor(y, [g.b, g.cout, g.ho, g.wo])
}

fn weight_grad(x: &FlexTensor, dy: &FlexTensor, g: Geom) -> FlexTensor {
    let (rows, n) = (g.rows(), g.cols());
    let cols = columns(x, g);
    let per_frame = with_values(dy, |dy| {
        product(g.b, g.cout, n, rows, Matrices::row_major(dy, g.cout, n), Matrices::row_major(&cols, rows, n).t())
    });
    let dw = Flex::float_sum_dim(f32_tensor(per_frame, [g.b, g.cout, rows]), 0);
    Flex::float_reshape(dw, Shape::new([g.cout, g.cin, g.k, g.k]))
}

fn input_grad(weight: &FlexTensor, dy: &FlexTensor, g: Geom) -> FlexTensor {
    let (rows, n) = (g.rows(), g.cols());
    let dcols = with_values(weight, |w| {
        let w_t = Matrices { batch: 0, ..Matrices::row_major(w, g.cout, rows).t() };
        with_values(dy, |dy| product(g.b, rows, g.cout, n, w_t, Matrices::row_major(dy, g.cout, n)))
    });
    f32_tensor(col2im(&dcols, g), [g.b, g.cin, g.h, g.w])
}

impl DenseConv for Flex {
    fn dense_conv2d(x: FlexTensor, weight: FlexTensor, stride: usize, padding: usize, winograd: bool) -> FlexTensor {
        let g = Geom::new(&x.shape(), &weight.shape(), stride, padding, winograd);
        forward(&x, &weight, g)
    }
}

impl<C: CheckpointStrategy> DenseConv for Autodiff<Flex, C> {
    fn dense_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        stride: usize,
        padding: usize,
        winograd: bool,
    ) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct DenseConvBackward;

        impl Backward<Flex, 2> for DenseConvBackward {
            type State = LinearState<Geom>;

            fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
                let g = ops.state.2;
                match g.winograd() {
                    // The output gradient in the transformed domain serves both gradients.
                    Some(z) => linear_backward(
                        ops,
                        grads,
                        |dy| winograd::output_grad_tiles(&dy, z),
                        |dm, x| winograd::weight_grad(x, dm, z),
                        |dm, w| winograd::input_grad(w, dm, z),
                    ),
                    None => linear_backward(
                        ops,
                        grads,
                        |dy| dy,
                        |dy, x| weight_grad(x, dy, g),
                        |dy, w| input_grad(w, dy, g),
                    ),
                }
            }
        }

        let g = Geom::new(&x.primitive().shape(), &weight.primitive().shape(), stride, padding, winograd);
        linear_forward::<C, _, _>(DenseConvBackward, x, weight, g, |x, w| forward(x, w, g))
    }
}

/// `conv.forward(x)`, through [`DenseConv`] where it applies: burn-flex, f32, a square kernel, equal strides and
/// symmetric padding, no bias, one group, no dilation, a kernel no larger than the padded input, no empty
/// dimension. 3x3 kernels with stride 1 and padding 1 run as Winograd F(2x2, 3x3) ([`crate::kernels::winograd`]), the
/// others as im2col.
#[must_use]
pub fn conv2d(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    dense(conv, x, true)
}

/// [`conv2d`] with im2col for every shape (no Winograd): the reference that the benchmarks and tests compare
/// the Winograd path with.
#[must_use]
pub fn conv2d_im2col(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    dense(conv, x, false)
}

fn dense(conv: &Conv2d, x: Tensor<4>, winograd: bool) -> Tensor<4> {
    let [_, _, kh, kw] = conv.weight.dims();
    let [b, _, h, w] = x.dims();
    let padding = match &conv.padding {
        PaddingConfig2d::Explicit(t, l, b, r) if t == l && l == b && b == r => Some(*t),
        PaddingConfig2d::Valid => Some(0),
        _ => None,
    };
    let fits = |n: usize| padding.is_some_and(|p| n + 2 * p >= kh);
    // Empty tensors (rayon's chunks must not be empty) go through the module.
    let dense = b > 0
        && h > 0
        && w > 0
        && kh == kw
        && conv.stride[0] == conv.stride[1]
        && conv.stride[0] >= 1
        && conv.dilation == [1, 1]
        && conv.groups == 1
        && conv.bias.is_none()
        && fits(h)
        && fits(w)
        && x.dtype() == DType::F32
        && conv.weight.val().dtype() == DType::F32
        && on_flex(&x.device());
    match (dense, padding) {
        (true, Some(p)) => {
            let out = <Dispatch as DenseConv>::dense_conv2d(
                x.into_dispatch(),
                conv.weight.val().into_dispatch(),
                conv.stride[0],
                p,
                winograd,
            );
            Tensor::from_dispatch(out)
        }
        _ => conv.forward(x),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::conv::Conv2dConfig;
    use burn::tensor::Distribution;

    use crate::kernels::tensor::testing::{assert_matches_reference, probe, values, worst};

    /// Values and both gradients against `Conv2d::forward` under burn's own autodiff, for strides 1 and 2,
    /// paddings 0 and 1, odd and even sizes.
    #[test]
    fn dense_convolution_matches_burn_values_and_gradients() {
        let device = Device::flex().autodiff();
        device.seed(9);
        for (k, s, p, h, w) in [
            (3, 1, 1, 7, 6),
            (3, 1, 1, 5, 5),
            (3, 1, 1, 1, 2),
            (3, 1, 1, 4, 9),
            (3, 2, 1, 9, 8),
            (3, 2, 1, 8, 7),
            (3, 1, 0, 5, 6),
            (1, 1, 0, 4, 3),
        ] {
            let conv = Conv2dConfig::new([5, 4], [k, k])
                .with_stride([s, s])
                .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
                .with_bias(false)
                .init(&device);
            let x = Tensor::<4>::random([2, 5, h, w], Distribution::Normal(0.0, 1.0), &device).require_grad();
            let y_ref = conv.forward(x.clone());
            let y = conv2d(&conv, x.clone());
            let case = format!("k {k} s {s} p {p} {h}x{w}");
            assert_matches_reference(&case, y, y_ref, &x, &conv.weight.val(), probe);
        }
    }

    /// Without autodiff (inference) the same values; a frozen weight still gives the input its gradient.
    #[test]
    fn dense_convolution_without_autodiff_and_with_a_frozen_weight() {
        let device = Device::flex();
        device.seed(4);
        let conv = Conv2dConfig::new([3, 6], [3, 3])
            .with_stride([2, 2])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .with_bias(false)
            .init(&device);
        let x = Tensor::<4>::random([1, 3, 10, 11], Distribution::Normal(0.0, 1.0), &device);
        let e = worst(&values(conv2d(&conv, x.clone())), &values(conv.forward(x)));
        assert!(e < 1e-5, "inference values off by {e}");

        let ad = Device::flex().autodiff();
        ad.seed(4);
        let conv = Conv2dConfig::new([3, 6], [3, 3])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .with_bias(false)
            .init(&ad)
            .no_grad();
        let x = Tensor::<4>::random([2, 3, 6, 5], Distribution::Normal(0.0, 1.0), &ad).require_grad();
        let g_ref = conv.forward(x.clone()).powf_scalar(2.0).sum().backward();
        let g = conv2d(&conv, x.clone()).powf_scalar(2.0).sum().backward();
        let e = worst(&values(x.grad(&g).unwrap()), &values(x.grad(&g_ref).unwrap()));
        assert!(e < 1e-5, "input gradient with a frozen weight off by {e}");
        assert!(conv.weight.grad(&g).is_none(), "a frozen weight gets no gradient");
    }

    /// Winograd against im2col on backbone-like sizes (more channels than the burn comparison), values and both
    /// gradients.
    #[test]
    fn winograd_matches_im2col() {
        let device = Device::flex().autodiff();
        device.seed(21);
        let conv = Conv2dConfig::new([16, 24], [3, 3])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .with_bias(false)
            .init(&device);
        let x = Tensor::<4>::random([2, 16, 13, 10], Distribution::Normal(0.0, 1.0), &device).require_grad();
        let dy = Tensor::<4>::random([2, 24, 13, 10], Distribution::Normal(0.0, 1.0), &device);
        let y_ref = conv2d_im2col(&conv, x.clone());
        let y = conv2d(&conv, x.clone());
        assert_matches_reference("Winograd", y, y_ref, &x, &conv.weight.val(), |y| (y * dy.clone()).sum());
    }

    #[test]
    fn flex_devices_take_the_dense_path() {
        assert!(on_flex(&Device::flex()));
        assert!(on_flex(&Device::flex().autodiff()));
    }

    #[test]
    fn valid_output_ranges() {
        // k 3, p 1, s 1 on 5: kk 0 -> o in [1, 5), kk 1 -> [0, 5), kk 2 -> [0, 4).
        assert_eq!(Geom::valid(0, 1, 1, 5, 5), (1, 5));
        assert_eq!(Geom::valid(1, 1, 1, 5, 5), (0, 5));
        assert_eq!(Geom::valid(2, 1, 1, 5, 5), (0, 4));
        // s 2, p 1 on 8 (out 4): kk 0 -> o s >= 1 -> o >= 1; kk 2 -> o 2 + 1 < 8 -> o <= 3.
        assert_eq!(Geom::valid(0, 2, 1, 8, 4), (1, 4));
        assert_eq!(Geom::valid(2, 2, 1, 8, 4), (0, 4));
        assert_eq!(Geom::valid(2, 2, 1, 7, 4), (0, 3));
    }
}
