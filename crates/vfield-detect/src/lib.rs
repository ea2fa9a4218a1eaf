//! # vfield-detect
//!
//! The only crate of the workspace that knows network layers: the [`Detector`] seam and PointPillars (Lang et al.
//! 2019) in burn, with everything around it that a LiDAR detector needs, in the order a frame flows through it
//! (OpenPCDet's story, one module per stage):
//!
//! | module | owns |
//! |---|---|
//! | [`config`] | the TOML configuration (profiles in `configs/`: `kitti`, `small`, `tiny`), saved resolved with each run |
//! | [`data`] | KITTI-format directories (through crashd-io) as samples and labelled frames |
//! | [`augment`] | the ordered augmentation list: GT sampling, external deformations, world transforms, range, shuffle |
//! | [`voxel`] | the deterministic pillar builder |
//! | [`pfn`] | the 9 point features and the pillar feature net |
//! | [`scatter`] | the BEV pseudo-image |
//! | [`backbone`] | the 2D backbone with upsampling |
//! | [`conv`], [`norm`] | the backbone's convolutions (im2col, or Winograd F(2x2, 3x3) for the stride-1 3x3 ones) and batch norm + ReLU as burn-flex operations with their own backward |
//! | [`head`] | the SSD anchor head |
//! | [`anchors`] | anchors on the feature map |
//! | [`coder`] | the box coder shared by targets, loss and decoding |
//! | [`targets`] | BEV-IoU anchor matching |
//! | [`loss`] | focal, smooth-L1 (sine difference) and direction losses |
//! | [`nms`] | decoding and rotated BEV NMS |
//! | [`pointpillars`] | the assembled network, implementing [`Detector`] |
//! | [`detector`] | the [`Detector`] trait, [`PointBatch`], [`Proposals`] |
//! | [`train`] | the training loop, checkpoints and resumption, the run directory |
//! | [`evaluate`] | batched inference and AP through vfield-eval |
//! | [`predict`] | KITTI-format prediction files |
//!
//! Backends: burn-flex on the CPU (`Device::flex()`, the default, always chosen explicitly), burn-wgpu behind the
//! `wgpu` cargo feature.
pub mod anchors;
pub mod augment;
pub mod backbone;
pub mod coder;
pub mod config;
pub mod conv;
pub mod data;
pub mod detector;
pub mod evaluate;
pub(crate) mod gemm;
pub mod head;
pub mod loss;
pub mod nms;
pub mod norm;
pub mod pfn;
pub mod pointpillars;
pub mod predict;
pub mod scatter;
pub mod targets;
pub mod train;
pub mod voxel;
pub(crate) mod winograd;

pub use burn::prelude::Device;
pub use config::Config;
pub use detector::{DetectError, Detector, PointBatch, Proposals};
pub use nms::Detection;
pub use pointpillars::PointPillars;
pub use targets::GtBox;
