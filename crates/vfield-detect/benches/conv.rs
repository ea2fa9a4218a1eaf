//! The backbone's 3x3 convolutions, forward + backward (input and weight gradients), on burn-flex: burn's
//! `Conv2d::forward` against `vfield_detect::conv::conv2d` (one im2col and one matrix product per pass, with its
//! own backward), on the small profile's backbone shapes with a batch of 2 frames (the learning check's).
#![allow(clippy::unwrap_used)]

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2dConfig;
use burn::prelude::*;
use burn::tensor::Distribution;
use criterion::{Criterion, criterion_group, criterion_main};

fn bench(c: &mut Criterion) {
    let ad = Device::flex().autodiff();
    ad.seed(1);
    let mut group = c.benchmark_group("conv3x3_fwd_bwd");
    for (cin, cout, hw, s) in
        [(32, 32, 160, 2), (32, 32, 80, 1), (32, 64, 80, 2), (64, 64, 40, 1), (64, 128, 40, 2), (128, 128, 20, 1)]
    {
        let conv = Conv2dConfig::new([cin, cout], [3, 3])
            .with_stride([s, s])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .with_bias(false)
            .init(&ad);
        let x0 = Tensor::<4>::random([2, cin, hw, hw], Distribution::Normal(0.0, 1.0), &ad);
        let g = Tensor::<4>::random([2, cout, hw / s, hw / s], Distribution::Normal(0.0, 1.0), &ad);
        let step = |dense: bool| {
            let x = x0.clone().detach().require_grad();
            let y = if dense { vfield_detect::conv::conv2d(&conv, x.clone()) } else { conv.forward(x.clone()) };
            let grads = (y * g.clone()).sum().backward();
            (x.grad(&grads).unwrap(), conv.weight.grad(&grads).unwrap())
        };
        let name = format!("{cin}->{cout} {hw}x{hw} s{s}");
        group.bench_function(format!("{name}/burn Conv2d"), |b| b.iter(|| step(false)));
        group.bench_function(format!("{name}/vfield conv2d"), |b| b.iter(|| step(true)));
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
