//! The SSD-style anchor head (OpenPCDet `AnchorHeadSingle`): 1x1 convolutions for class scores, 7 box residuals
//! and direction bins per anchor, reshaped to the anchor order of [`crate::model::anchors::AnchorGrid`].

use burn::module::{Initializer, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::prelude::*;

/// The head.
#[derive(Module, Debug)]
pub struct Head {
    cls: Conv2d,
    reg: Conv2d,
    dir: Option<Conv2d>,
    per_location: usize,
    num_classes: usize,
    num_dir_bins: usize,
}

/// Raw outputs, anchor-major: `cls [B, A, C]`, `reg [B, A, 7]`, `dir [B, A, bins]`.
#[derive(Debug, Clone)]
pub struct HeadOutput {
    /// Class logits.
    pub cls: Tensor<3>,
    /// Box residuals.
    pub reg: Tensor<3>,
    /// Direction logits.
    pub dir: Option<Tensor<3>>,
}

impl Head {
    /// A head over `in_channels` with the focal-loss prior on the class bias and N(0, 0.001) box weights, as
    /// OpenPCDet initialises it.
    #[must_use]
    pub fn new(
        in_channels: usize,
        per_location: usize,
        num_classes: usize,
        num_dir_bins: Option<usize>,
        prior: f32,
        device: &Device,
    ) -> Self {
        let mut cls = Conv2dConfig::new([in_channels, per_location * num_classes], [1, 1]).init(device);
        let p = f64::from(prior.clamp(1e-6, 1.0 - 1e-6));
        let bias = -((1.0 - p) / p).ln();
        cls.bias = Some(Param::from_tensor(Tensor::full([per_location * num_classes], bias, device)));
        let reg = Conv2dConfig::new([in_channels, per_location * 7], [1, 1])
            .with_initializer(Initializer::Normal { mean: 0.0, std: 0.001 })
            .init(device);
        let dir = num_dir_bins.map(|b| Conv2dConfig::new([in_channels, per_location * b], [1, 1]).init(device));
        Self { cls, reg, dir, per_location, num_classes, num_dir_bins: num_dir_bins.unwrap_or(0) }
    }

    /// `[B, C_in, fy, fx]` -> per-anchor outputs.
    ///
    /// The three 1x1 convolutions are matrix products on the feature map laid out as `[B fy fx, C_in]` (one
    /// permute shared by the three): the same values as `Conv2d::forward` followed by the permute to anchor
    /// order, with the modules' weights, but the backward pass is matrix products instead of burn-flex's
    /// transposed-convolution loop.
    #[must_use]
    pub fn forward(&self, x: Tensor<4>) -> HeadOutput {
        let [b, cin, fy, fx] = x.dims();
        let a = fy * fx * self.per_location;
        let rows = x.permute([0, 2, 3, 1]).reshape([b * fy * fx, cin]);
        let to_anchors = |conv: &Conv2d, k: usize| conv_1x1(conv, rows.clone()).reshape([b, a, k]);
        HeadOutput {
            cls: to_anchors(&self.cls, self.num_classes),
            reg: to_anchors(&self.reg, 7),
            dir: self.dir.as_ref().map(|d| to_anchors(d, self.num_dir_bins)),
        }
    }
}

/// A 1x1 convolution (stride 1, no padding, one group) applied to rows `[n, C_in]`: `rows W^T + bias`.
fn conv_1x1(conv: &Conv2d, rows: Tensor<2>) -> Tensor<2> {
    let [cout, cin, _, _] = conv.weight.dims();
    let y = rows.matmul(conv.weight.val().reshape([cout, cin]).transpose());
    match &conv.bias {
        Some(bias) => y + bias.val().reshape([1, cout]),
        None => y,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matrix_product_head_equals_conv_then_permute() {
        let device = Device::flex();
        device.seed(5);
        let head = Head::new(12, 2, 1, Some(2), 0.01, &device);
        let x = Tensor::<4>::random([2, 12, 3, 5], burn::tensor::Distribution::Normal(0.0, 1.0), &device);
        let out = head.forward(x.clone());
        let reference = |conv: &Conv2d, k: usize| -> Vec<f32> {
            conv.forward(x.clone()).permute([0, 2, 3, 1]).reshape([2, 30, k]).into_data().try_into_vec().unwrap()
        };
        let close = |a: Vec<f32>, b: Tensor<3>| {
            let b: Vec<f32> = b.into_data().try_into_vec().unwrap();
            assert_eq!(a.len(), b.len());
            a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-5)
        };
        assert!(close(reference(&head.cls, 1), out.cls));
        assert!(close(reference(&head.reg, 7), out.reg));
        assert!(close(reference(head.dir.as_ref().unwrap(), 2), out.dir.unwrap()));
    }
}
