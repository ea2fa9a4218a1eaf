//! # vfield-detect
//!
//! The only crate of the workspace that knows network layers: the [`Detector`] seam and PointPillars (Lang et al.
//! 2019) in burn, with everything around it that a LiDAR detector needs, in folders a reader of OpenPCDet knows,
//! in the order a frame flows through them:
//!
//! | module | owns |
//! |---|---|
//! | [`config`] | the TOML configuration (profiles in `configs/`: `kitti`, `small`, `tiny`), saved resolved with each run |
//! | [`data`] | frames from any [`crashd_io::FrameSource`] as training samples and labelled frames |
//! | [`augment`] | the ordered augmentation list: GT sampling, external steps, world transforms, range, shuffle |
//! | [`model`] | the network by stage (pillars, PFN, scatter, backbone, head, anchors, losses) and [`PointPillars`] |
//! | [`kernels`] | burn-flex operations with their own backward: convolutions, batch norm + ReLU |
//! | [`targets`] | BEV-IoU anchor matching |
//! | [`post`] | the box coder, the one decoder of raw outputs, rotated NMS, box voting |
//! | [`detector`] | the [`Detector`] trait, [`Frozen`], [`PointBatch`], [`Proposals`], [`AnchorProposal`] |
//! | [`run`] | the [`run::train::Trainer`], evaluation, prediction files, backends by name |
//!
//! Backends: burn-flex on the CPU (`Device::flex()`, the default, always chosen explicitly), burn-wgpu behind the
//! `wgpu` cargo feature.
pub mod augment;
pub mod config;
pub mod data;
pub mod detector;
pub mod kernels;
pub mod model;
pub mod post;
pub mod run;
pub mod targets;

pub use burn::prelude::Device;
pub use config::Config;
pub use data::{LabelledFrame, Sample};
pub use detector::{AnchorProposal, DetectError, Detector, Frozen, PointBatch, Proposals};
pub use model::{ModelError, PointPillars};
pub use post::nms::Detection;
pub use targets::GtBox;
