//! Batch norm + ReLU in training mode, forward + backward (input, gamma and beta gradients), and with running
//! statistics (inference), on burn-flex: burn's `relu(BatchNorm::forward)` against
//! `vfield_detect::kernels::norm::batch_norm_relu` (one operation per pass, with its own backward), on backbone shapes of
//! the small profile (batch 2) and of the KITTI profile (batch 1).
#![allow(clippy::unwrap_used)]

mod common;

use burn::nn::BatchNormConfig;
use burn::prelude::*;
use burn::tensor::Distribution;
use burn::tensor::activation::relu;
use criterion::{Criterion, criterion_group, criterion_main};
use vfield_detect::kernels::norm::batch_norm_relu;

fn bench(c: &mut Criterion) {
    common::keep_freed_memory();
    let ad = Device::flex().autodiff();
    ad.seed(1);
    let mut group = c.benchmark_group("bn_relu");
    for [b, ch, h, w] in [[2, 32, 80, 80], [2, 64, 40, 40], [1, 64, 248, 216], [1, 128, 124, 108]] {
        let norm = BatchNormConfig::new(ch).with_epsilon(1e-3).with_momentum(0.01).init(&ad);
        let x0 = Tensor::<4>::random([b, ch, h, w], Distribution::Normal(0.0, 1.0), &ad);
        let g = Tensor::<4>::random([b, ch, h, w], Distribution::Normal(0.0, 1.0), &ad);
        let step = |fused: bool| {
            let x = x0.clone().detach().require_grad();
            let y = if fused { batch_norm_relu(&norm, x.clone()) } else { relu(norm.forward(x.clone())) };
            let grads = (y * g.clone()).sum().backward();
            (x.grad(&grads).unwrap(), norm.gamma.grad(&grads).unwrap())
        };
        let name = format!("{b}x{ch}x{h}x{w}");
        group.bench_function(format!("{name}/train burn"), |bch| bch.iter(|| step(false)));
        group.bench_function(format!("{name}/train vfield"), |bch| bch.iter(|| step(true)));

        let flex = Device::flex();
        let frozen = BatchNormConfig::new(ch).with_epsilon(1e-3).init(&flex);
        let x = Tensor::<4>::random([b, ch, h, w], Distribution::Normal(0.0, 1.0), &flex);
        group.bench_function(format!("{name}/inference burn"), |bch| bch.iter(|| relu(frozen.forward(x.clone()))));
        group
            .bench_function(format!("{name}/inference vfield"), |bch| bch.iter(|| batch_norm_relu(&frozen, x.clone())));
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
