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
