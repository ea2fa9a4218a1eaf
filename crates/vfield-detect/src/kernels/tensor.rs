//! The host-side tensor helpers the burn-flex kernels share: a contiguous f32 view of a tensor, a tensor from a
//! vector, and whether a device is burn-flex (where the kernels apply; every other device takes burn's modules).

use burn::backend::DispatchDevice;
use burn::backend::flex::FlexTensor;
use burn::prelude::*;
use burn::tensor::{Shape, TensorData};

/// A burn-flex f32 tensor holding `values` in row-major order.
pub(crate) fn f32_tensor(values: Vec<f32>, shape: impl Into<Shape>) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, shape.into()))
}

/// `f` on the values of an f32 tensor in row-major order (copied first where the tensor is a strided view).
pub(crate) fn with_values<R>(t: &FlexTensor, f: impl FnOnce(&[f32]) -> R) -> R {
    let t = t.to_contiguous();
    let start = t.layout().start_offset();
    f(&t.storage::<f32>()[start..start + t.layout().num_elements()])
}

/// Whether `device` is burn-flex, with or without autodiff.
pub(crate) fn on_flex(device: &Device) -> bool {
    matches!(device.clone().inner().as_dispatch(), DispatchDevice::Flex(_))
}

/// Helpers the kernels' tests share.
#[cfg(test)]
pub(crate) mod testing {
    use burn::prelude::*;

    /// A tensor's values in row-major order.
    pub(crate) fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().try_into_vec().unwrap()
    }

    /// The largest absolute difference between `a` and `b`, relative to `b`'s largest magnitude (at least 1).
    pub(crate) fn worst(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        let scale = b.iter().fold(1.0f32, |m, v| m.max(v.abs()));
        a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max) / scale
    }

    /// A weighted sum of every value of `y` (weights `sin(i)`), so that each value gets a gradient of its own.
    pub(crate) fn probe<const D: usize>(y: Tensor<D>) -> Tensor<1> {
        let m = Tensor::<1, Int>::arange(0..y.dims().iter().product::<usize>() as i64, &y.device());
        (y.clone() * m.float().reshape(y.dims()).sin()).sum()
    }

    /// Asserts that a kernel's output `y` matches the reference `y_ref`, both computed from the input `x` and the
    /// weight `w`: the values, and the gradients of `x` and `w` that the scalar `loss` of each output gives, all
    /// within 1e-5 ([`worst`]). `case` names the case in a failure.
    pub(crate) fn assert_matches_reference(
        case: &str,
        y: Tensor<4>,
        y_ref: Tensor<4>,
        x: &Tensor<4>,
        w: &Tensor<4>,
        loss: impl Fn(Tensor<4>) -> Tensor<1>,
    ) {
        assert_eq!(y.dims(), y_ref.dims(), "{case}: shapes");
        let e = worst(&values(y.clone()), &values(y_ref.clone()));
        assert!(e < 1e-5, "{case}: values off by {e}");
        let g_ref = loss(y_ref).backward();
        let g = loss(y).backward();
        let e = worst(&values(x.grad(&g).unwrap()), &values(x.grad(&g_ref).unwrap()));
        assert!(e < 1e-5, "{case}: input gradient off by {e}");
        let e = worst(&values(w.grad(&g).unwrap()), &values(w.grad(&g_ref).unwrap()));
        assert!(e < 1e-5, "{case}: weight gradient off by {e}");
    }
}
