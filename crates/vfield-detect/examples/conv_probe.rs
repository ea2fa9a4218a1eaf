//! Probe: burn's `Conv2d` (forward + backward through burn-flex's convolution and its transposed-convolution input
//! gradient) against a 3x3 convolution written as im2col by nine shifted slices and one matrix product, on the
//! small profile's backbone shapes (batch 1). Prints the median of 12 runs of each and the largest differences of
//! output and gradients. `cargo run --release -p vfield-detect --example conv_probe`. Result (docs/BENCHMARKS.md):
//! no overall gain, so the backbone keeps burn's convolution.
#![allow(clippy::unwrap_used)]

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2dConfig;
use burn::prelude::*;
use burn::tensor::Distribution;
use std::time::Instant;

/// 3x3 convolution, padding 1, no bias: nine (strided) slices of the padded input stacked as `[B, C 9, Ho Wo]`, then
/// one matrix product with the weights as `[O, C 9]`.
fn im2col_conv(x: Tensor<4>, w: Tensor<4>, stride: usize) -> Tensor<4> {
    let [b, c, h, wd] = x.dims();
    let [o, _, _, _] = w.dims();
    let ho = (h + 2 - 3) / stride + 1;
    let wo = (wd + 2 - 3) / stride + 1;
    let xp = x.pad((1, 1, 1, 1), burn::tensor::ops::PadMode::Constant(0.0));
    let mut taps = Vec::with_capacity(9);
    for i in 0..3 {
        for j in 0..3 {
            let t = xp.clone().slice(burn::tensor::s![
                ..,
                ..,
                i..i + (ho - 1) * stride + 1;stride,
                j..j + (wo - 1) * stride + 1;stride
            ]);
            taps.push(t.reshape([b, c, 1, ho * wo]));
        }
    }
    let cols = Tensor::cat(taps, 2).reshape([b, c * 9, ho * wo]);
    w.reshape([1, o, c * 9]).matmul(cols).reshape([b, o, ho, wo])
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let device = Device::flex();
    device.seed(1);
    let ad = device.autodiff();
    for (c, o, hw, s) in
        [(32, 32, 160, 2), (32, 32, 80, 1), (32, 64, 80, 2), (64, 64, 40, 1), (64, 128, 40, 2), (128, 128, 20, 1)]
    {
        let conv = Conv2dConfig::new([c, o], [3, 3])
            .with_stride([s, s])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .with_bias(false)
            .init(&ad);
        let x0 = Tensor::<4>::random([1, c, hw, hw], Distribution::Normal(0.0, 1.0), &ad);
        let g = Tensor::<4>::random([1, o, hw / s, hw / s], Distribution::Normal(0.0, 1.0), &ad);
        let run = |im2col: bool| {
            let x = x0.clone().detach().require_grad();
            let w = conv.weight.val().detach().require_grad();
            let t = Instant::now();
            let y = if im2col { im2col_conv(x.clone(), w.clone(), s) } else { conv.forward(x.clone()) };
            let grads = (y.clone() * g.clone()).sum().backward();
            let gx = x.grad(&grads).unwrap();
            let gw = if im2col { w.grad(&grads) } else { conv.weight.val().grad(&grads) }.unwrap();
            (t.elapsed().as_secs_f64() * 1e3, y.inner(), gx, gw)
        };
        let (mut ta, mut tb) = (Vec::new(), Vec::new());
        let mut last = None;
        for _ in 0..12 {
            let a = run(false);
            let b = run(true);
            ta.push(a.0);
            tb.push(b.0);
            last = Some((a, b));
        }
        let (a, b) = last.unwrap();
        let d = |p: Tensor<4>, q: Tensor<4>| (p - q).abs().max().into_scalar::<f32>();
        println!(
            "in {c} out {o} {hw}x{hw} stride {s}: burn Conv2d {:.2} ms, im2col {:.2} ms; max diff y {:.1e} dx {:.1e} dw {:.1e}",
            median(ta),
            median(tb),
            d(a.1, b.1),
            d(a.2, b.2),
            d(a.3, b.3)
        );
    }
}
