//! The network by stage, as OpenPCDet names them: the pillar builder (`voxel`), the pillar feature net (`pfn`),
//! the BEV scatter, the 2D backbone, the anchor head with its anchors, the losses, and [`PointPillars`]
//! assembling them behind the [`crate::Detector`] seam.

pub mod anchors;
pub mod backbone;
pub mod head;
pub mod loss;
pub mod pfn;
pub mod pointpillars;
pub mod scatter;
pub mod voxel;

pub use pointpillars::{ModelError, PointPillars};
