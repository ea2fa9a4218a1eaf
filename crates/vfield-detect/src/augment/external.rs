//! The seam for scene-level steps supplied from outside this crate (the 3D-VField field augmentation of
//! vfield-core plugs in here): they run in the sensor frame, before the world flip / rotation / scaling.

use std::fmt::Debug;

use vfield_geom::rng::SplitMix64;

use super::AugmentError;
use crate::data::Sample;

/// A scene-level augmentation supplied from outside this crate (the field augmentation of 3D-VField plugs in
/// here). It runs in the sensor frame: before the world flip / rotation / scaling.
pub trait SceneAugment: Debug + Send + Sync {
    /// The name the config's `external` step refers to.
    fn name(&self) -> &str;
    /// Changes the sample in place.
    ///
    /// # Errors
    /// [`AugmentError::Step`] when it cannot be applied.
    fn apply(&self, sample: &mut Sample, rng: &mut SplitMix64) -> Result<(), AugmentError>;
}
