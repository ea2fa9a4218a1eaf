//! The 2D backbone (Lang et al. 2019, OpenPCDet `BaseBEVBackbone`): strided blocks of 3x3 conv + BN + ReLU, each
//! upsampled by a transposed convolution to a common resolution and concatenated.

use burn::nn::conv::{Conv2d, Conv2dConfig, ConvTranspose2d, ConvTranspose2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::prelude::*;

use crate::config::BackboneConfig;
use crate::kernels::norm::batch_norm_relu;

/// Conv 3x3 (no bias) + BN + ReLU.
#[derive(Module, Debug)]
pub struct ConvBnRelu {
    conv: Conv2d,
    norm: BatchNorm,
}

impl ConvBnRelu {
    fn new(cin: usize, cout: usize, stride: usize, eps: f64, momentum: f64, device: &Device) -> Self {
        Self {
            conv: Conv2dConfig::new([cin, cout], [3, 3])
                .with_stride([stride, stride])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .with_bias(false)
                .init(device),
            norm: BatchNormConfig::new(cout).with_epsilon(eps).with_momentum(momentum).init(device),
        }
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        batch_norm_relu(&self.norm, crate::kernels::conv::conv2d(&self.conv, x))
    }
}

/// Transposed conv (kernel = stride, no bias) + BN + ReLU.
#[derive(Module, Debug)]
pub struct DeconvBnRelu {
    deconv: ConvTranspose2d,
    norm: BatchNorm,
}

/// One block: its convolutions and its upsampling.
#[derive(Module, Debug)]
pub struct Block {
    convs: Vec<ConvBnRelu>,
    up: DeconvBnRelu,
}

/// The backbone.
#[derive(Module, Debug)]
pub struct Backbone {
    blocks: Vec<Block>,
}

impl Backbone {
    /// A backbone on a canvas of `in_channels`.
    #[must_use]
    pub fn new(cfg: &BackboneConfig, in_channels: usize, eps: f64, momentum: f64, device: &Device) -> Self {
        let mut cin = in_channels;
        let mut blocks = Vec::new();
        for i in 0..cfg.channels.len() {
            let c = cfg.channels[i];
            let mut convs = vec![ConvBnRelu::new(cin, c, cfg.strides[i], eps, momentum, device)];
            for _ in 1..cfg.convs_per_block[i] {
                convs.push(ConvBnRelu::new(c, c, 1, eps, momentum, device));
            }
            let s = cfg.upsample_strides[i];
            let u = cfg.upsample_channels[i];
            let up = DeconvBnRelu {
                deconv: ConvTranspose2dConfig::new([c, u], [s, s]).with_stride([s, s]).with_bias(false).init(device),
                norm: BatchNormConfig::new(u).with_epsilon(eps).with_momentum(momentum).init(device),
            };
            blocks.push(Block { convs, up });
            cin = c;
        }
        Self { blocks }
    }

    /// The batch norms, block by block: the convolutions' in order, then the upsampling's.
    pub(crate) fn batch_norms_mut(&mut self) -> impl Iterator<Item = &mut BatchNorm> {
        self.blocks.iter_mut().flat_map(|b| b.convs.iter_mut().map(|c| &mut c.norm).chain([&mut b.up.norm]))
    }

    /// `[B, C, ny, nx]` -> the upsampled maps, block by block (`[B, upsample_channels[i], ny / s, nx / s]`; their
    /// channel-wise concatenation is the backbone's output): what [`crate::model::head::Head::forward_maps`] takes
    /// without concatenating them.
    #[must_use]
    pub fn maps(&self, x: Tensor<4>) -> Vec<Tensor<4>> {
        let mut x = x;
        let mut ups = Vec::with_capacity(self.blocks.len());
        for b in &self.blocks {
            for c in &b.convs {
                x = c.forward(x);
            }
            ups.push(batch_norm_relu(&b.up.norm, upsample(&b.up.deconv, x.clone())));
        }
        ups
    }
}

/// A transposed convolution whose square kernel equals its stride and has no padding or bias (the backbone's
/// upsampling) as one matrix product: each input cell owns an `s x s` block of the output, so
/// `out[b, o, h s + i, w s + j] = sum_c x[b, c, h, w] W[c, o, i, j]` ([`crate::kernels::upsample`], on burn-flex
/// with its own backward pass). The same values as `ConvTranspose2d::forward` (unit-tested), with the weights of
/// the module, but the backward pass is two matrix products instead of burn-flex's scalar col2im loop. Other
/// shapes go through the module.
#[must_use]
pub fn upsample(deconv: &ConvTranspose2d, x: Tensor<4>) -> Tensor<4> {
    let w = deconv.weight.val();
    let [_, _, kh, kw] = w.dims();
    let stride = deconv.stride;
    let simple = kh == kw
        && kh == stride[0]
        && kw == stride[1]
        && deconv.bias.is_none()
        && deconv.groups == 1
        && deconv.dilation == [1, 1]
        && deconv.padding == [0, 0]
        && deconv.padding_out == [0, 0];
    if !simple {
        return deconv.forward(x);
    }
    crate::kernels::upsample::dense_upsample(x, w)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matrix_product_upsampling_equals_conv_transpose() {
        let device = Device::flex();
        device.seed(2);
        for s in [1usize, 2, 4] {
            let deconv = ConvTranspose2dConfig::new([6, 5], [s, s]).with_stride([s, s]).with_bias(false).init(&device);
            let x = Tensor::<4>::random([2, 6, 3, 4], burn::tensor::Distribution::Normal(0.0, 1.0), &device);
            let a: Vec<f32> = deconv.forward(x.clone()).into_data().try_into_vec().unwrap();
            let out = upsample(&deconv, x);
            assert_eq!(out.dims(), [2, 5, 3 * s, 4 * s]);
            let b: Vec<f32> = out.into_data().try_into_vec().unwrap();
            let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
            assert!(worst < 1e-5, "stride {s}: {worst}");
        }
    }
}
