//! The object-deformation policy: which objects of a scene a [`vfield_geom::Deformation`] (a learned field, SN
//! resizing) deforms, as a [`SceneAugment`] step.

use nalgebra::Point3;
use vfield_bank::ObjectPolicy;
use vfield_geom::rng::SplitMix64;
use vfield_geom::{DeformContext, Deformation};

use super::{AugmentError, SceneAugment};
use crate::data::Sample;

/// Any [`vfield_geom::Deformation`] (a learned field, SN resizing, point noise) as a scene step.
#[derive(Debug)]
pub struct ObjectDeformation {
    /// The name the config refers to.
    pub name: String,
    /// The deformation.
    pub deformation: Box<dyn Deformation>,
    /// Which objects (the bank's policy, so every scene-level step chooses the same way).
    pub choice: ObjectPolicy,
    /// Only objects of these class indices (empty: all).
    pub classes: Vec<usize>,
    /// Sensor origin (the rays the points slide along).
    pub origin: Point3<f64>,
}

impl SceneAugment for ObjectDeformation {
    fn name(&self) -> &str {
        &self.name
    }

    fn apply(&self, sample: &mut Sample, rng: &mut SplitMix64) -> Result<(), AugmentError> {
        let eligible: Vec<usize> = (0..sample.boxes.len())
            .filter(|&i| self.classes.is_empty() || self.classes.contains(&sample.classes[i]))
            .collect();
        let chosen = self.choice.choose(eligible, rng);
        // The points of every chosen box, found in one pass over the frame (a deformation keeps each point in its
        // own box, so the lists stay valid from one object to the next).
        let boxes: Vec<_> = chosen.iter().map(|&i| sample.boxes[i]).collect();
        let inside = vfield_geom::points_in_boxes(&sample.points, &boxes, 0.0);
        for (&i, idx) in chosen.iter().zip(&inside) {
            let mut ctx = DeformContext { origin: self.origin, rng: &mut *rng, inside: Some(idx) };
            let mut b = sample.boxes[i];
            self.deformation.apply(&mut sample.points, &mut b, &mut ctx).map_err(|source| AugmentError::Step {
                step: self.name.clone(),
                frame: sample.id.clone(),
                object: i,
                source,
            })?;
            sample.boxes[i] = b;
        }
        Ok(())
    }
}
