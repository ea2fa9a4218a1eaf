//! The three places that reach below burn's `Tensor` API: the backbone's convolutions, its upsampling and batch
//! norm + ReLU as burn backend extensions for burn-flex (and autodiff over it) with their own backward passes, each
//! falling back to burn's module or tensor operations on every other device. How and why: docs/METHOD.md,
//! "vfield-detect's burn-flex kernels".

pub mod conv;
pub(crate) mod gemm;
pub(crate) mod linear;
pub mod norm;
pub(crate) mod tensor;
pub mod upsample;
pub(crate) mod winograd;
