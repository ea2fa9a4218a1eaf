//! The backbone's 3x3 convolutions, forward + backward (input and weight gradients), on burn-flex: burn's
//! `Conv2d::forward` against `vfield_detect::kernels::conv::conv2d` (one im2col and one matrix product per pass, with its
//! own backward; Winograd F(2x2, 3x3) for the stride-1 ones) and `conv::conv2d_im2col` (im2col for all), on the
//! small profile's backbone shapes with a batch of 2 frames (the learning check's) and the kitti profile's
//! stride-1 shapes with one frame (the train-step bench's).
#![allow(clippy::unwrap_used)]

mod common;

use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::prelude::*;
use burn::tensor::Distribution;
use criterion::{Criterion, criterion_group, criterion_main};

fn bench(c: &mut Criterion) {
    common::keep_freed_memory();
    let ad = Device::flex().autodiff();
    ad.seed(1);
    let mut group = c.benchmark_group("conv3x3_fwd_bwd");
    // (in, out, height, width, stride, frames): the small profile's backbone with the learning check's batch of
    // 2, then the kitti profile's stride-1 convolutions with the train-step bench's single frame.
    let small = [
        (32, 32, 160, 160, 2, 2),
        (32, 32, 80, 80, 1, 2),
        (32, 64, 80, 80, 2, 2),
        (64, 64, 40, 40, 1, 2),
        (64, 128, 40, 40, 2, 2),
        (128, 128, 20, 20, 1, 2),
    ];
    let kitti = [(64, 64, 248, 216, 1, 1), (128, 128, 124, 108, 1, 1), (256, 256, 62, 54, 1, 1)];
    for (cin, cout, h, w, s, frames) in small.into_iter().chain(kitti) {
        let conv = Conv2dConfig::new([cin, cout], [3, 3])
            .with_stride([s, s])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .with_bias(false)
            .init(&ad);
        let x0 = Tensor::<4>::random([frames, cin, h, w], Distribution::Normal(0.0, 1.0), &ad);
        let g = Tensor::<4>::random([frames, cout, h / s, w / s], Distribution::Normal(0.0, 1.0), &ad);
        let step = |f: fn(&Conv2d, Tensor<4>) -> Tensor<4>| {
            let x = x0.clone().detach().require_grad();
            let grads = (f(&conv, x.clone()) * g.clone()).sum().backward();
            (x.grad(&grads).unwrap(), conv.weight.grad(&grads).unwrap())
        };
        let name = format!("{cin}->{cout} {h}x{w} s{s} b{frames}");
        group.sample_size(if h * w > 20_000 { 10 } else { 30 });
        if h * w <= 20_000 {
            // burn's own convolution takes seconds per step on the kitti maps.
            group.bench_function(format!("{name}/burn Conv2d"), |b| b.iter(|| step(|m, x| m.forward(x))));
        }
        group
            .bench_function(format!("{name}/vfield conv2d"), |b| b.iter(|| step(vfield_detect::kernels::conv::conv2d)));
        if s == 1 {
            group.bench_function(format!("{name}/vfield conv2d_im2col"), |b| {
                b.iter(|| step(vfield_detect::kernels::conv::conv2d_im2col))
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
