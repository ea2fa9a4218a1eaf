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
    #[must_use]
    pub fn forward(&self, x: Tensor<4>) -> HeadOutput {
        self.forward_maps(vec![x])
    }

    /// The per-anchor outputs of the channel-wise concatenation of `maps` (each `[B, C_i, fy, fx]`, the
    /// `C_i` summing to `C_in`), without concatenating them.
    ///
    /// The three 1x1 convolutions are batched matrix products on each map as it lies, `[B, C_i, fy fx]`, with
    /// their weights stacked, `[K, C_in]` (`K` the three output widths together), and summed over the maps;
    /// only the product, `K` rows to the maps' `C_in`, is transposed to anchor order. The same values as
    /// `Conv2d::forward` of the concatenation followed by the permute to anchor order, with the modules' weights,
    /// but the backward pass is matrix products instead of burn-flex's transposed-convolution loop, and neither
    /// pass copies the wide feature maps (no concatenation, no channels-last copy, no slices of the gradient).
    ///
    /// # Panics
    /// If `maps` is empty.
    #[must_use]
    pub fn forward_maps(&self, maps: Vec<Tensor<4>>) -> HeadOutput {
        let [b, _, fy, fx] = maps[0].dims();
        let cin: usize = maps.iter().map(|m| m.dims()[1]).sum();
        let a = fy * fx * self.per_location;
        let convs: Vec<(&Conv2d, usize)> = [(&self.cls, self.num_classes), (&self.reg, 7)]
            .into_iter()
            .chain(self.dir.as_ref().map(|d| (d, self.num_dir_bins)))
            .collect();
        let widths: Vec<usize> = convs.iter().map(|(c, _)| width_of(c)).collect();
        let k: usize = widths.iter().sum();
        let weight =
            Tensor::cat(convs.iter().zip(&widths).map(|((c, _), &w)| c.weight.val().reshape([w, cin])).collect(), 0);
        let bias = Tensor::cat(convs.iter().map(|(c, _)| bias_of(c)).collect(), 0);
        let mut y = bias.reshape([1, k, 1]);
        let mut c0 = 0;
        for m in maps {
            let ci = m.dims()[1];
            let w = weight.clone().slice([0..k, c0..c0 + ci]).reshape([1, k, ci]);
            y = w.matmul(m.reshape([b, ci, fy * fx])) + y;
            c0 += ci;
        }
        let mut outs = Vec::with_capacity(convs.len());
        let mut start = 0;
        for (&(_, per_anchor), &w) in convs.iter().zip(&widths) {
            outs.push(
                y.clone().slice([0..b, start..start + w, 0..fy * fx]).swap_dims(1, 2).reshape([b, a, per_anchor]),
            );
            start += w;
        }
        let mut outs = outs.into_iter();
        let (Some(cls), Some(reg)) = (outs.next(), outs.next()) else {
            unreachable!("the head has a class and a box convolution")
        };
        HeadOutput { cls, reg, dir: outs.next() }
    }
}

/// The output width of a 1x1 convolution.
fn width_of(conv: &Conv2d) -> usize {
    conv.weight.dims()[0]
}

/// A 1x1 convolution's bias, zeros where it has none.
fn bias_of(conv: &Conv2d) -> Tensor<1> {
    conv.bias.as_ref().map_or_else(|| Tensor::zeros([width_of(conv)], &conv.weight.device()), Param::val)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::tensor::testing::{probe, values};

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

    /// Under autodiff, the head of two maps has the input's and every weight's and bias's gradient of
    /// `Conv2d::forward` of their concatenation followed by the permute to anchor order, for a batch of 3 with
    /// and without direction bins.
    #[test]
    fn matrix_product_head_has_the_gradients_of_conv_then_permute() {
        let device = Device::flex().autodiff();
        device.seed(6);
        for dir in [Some(2), None] {
            let head = Head::new(10, 2, 1, dir, 0.01, &device);
            let x = Tensor::<4>::random([3, 10, 4, 3], burn::tensor::Distribution::Normal(0.0, 1.0), &device)
                .require_grad();
            // Two maps of 4 and 6 channels, as the backbone gives them: the same as the head of their concatenation.
            let maps = vec![x.clone().slice([0..3, 0..4, 0..4, 0..3]), x.clone().slice([0..3, 4..10, 0..4, 0..3])];
            let out = head.forward_maps(maps);
            let mut total = probe(out.cls) + probe(out.reg);
            let reference =
                |conv: &Conv2d, k: usize| probe(conv.forward(x.clone()).permute([0, 2, 3, 1]).reshape([3, 24, k]));
            let mut total_ref = reference(&head.cls, 1) + reference(&head.reg, 7);
            if let (Some(d), Some(conv)) = (out.dir, head.dir.as_ref()) {
                total = total + probe(d);
                total_ref = total_ref + reference(conv, 2);
            }
            let (g, g_ref) = (total.backward(), total_ref.backward());
            let close = |a: Tensor<4>, b: Tensor<4>, what: &str| {
                let (a, b) = (values(a), values(b));
                let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
                assert!(worst < 1e-4, "{what} (dir {dir:?}): off by {worst}");
            };
            close(x.grad(&g).unwrap(), x.grad(&g_ref).unwrap(), "input gradient");
            for (conv, name) in
                [(&head.cls, "cls"), (&head.reg, "reg")].into_iter().chain(head.dir.as_ref().map(|d| (d, "dir")))
            {
                close(conv.weight.grad(&g).unwrap(), conv.weight.grad(&g_ref).unwrap(), name);
                let (b, b_ref) =
                    (conv.bias.as_ref().unwrap().grad(&g).unwrap(), conv.bias.as_ref().unwrap().grad(&g_ref).unwrap());
                close(b.reshape([1, 1, 1, -1]), b_ref.reshape([1, 1, 1, -1]), name);
            }
        }
    }
}
