//! The 3D-VField augmentation step (paper Sec. 3.3) of the pipeline: a [`FieldBank`]'s fields deform objects of
//! the bank's class, one random object per scene (or a share of them), each by a random variant of the field of
//! its group. The bank is vfield-bank's, which needs no deep-learning stack; this step only adapts it to a
//! [`Sample`] and the pipeline's seeded generator.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use nalgebra::Point3;
use vfield_bank::{FieldBank, ObjectPolicy, ScenePolicy};
use vfield_geom::rng::SplitMix64;

use super::{AugmentError, SceneAugment};
use crate::data::Sample;

/// The 3D-VField step: which bank, which class, which objects.
#[derive(Debug, Clone)]
pub struct VfieldAugment {
    bank: Arc<FieldBank>,
    class: usize,
    policy: ScenePolicy,
    source: PathBuf,
}

/// `fraction` as a policy: `None` is the paper's one object per scene.
///
/// # Errors
/// [`AugmentError::Config`] for a fraction outside `[0, 1]`.
pub fn object_policy(step: &str, fraction: Option<f64>) -> Result<ObjectPolicy, AugmentError> {
    match fraction {
        None => Ok(ObjectPolicy::One),
        Some(f) if (0.0..=1.0).contains(&f) => Ok(ObjectPolicy::Fraction(f)),
        Some(f) => Err(AugmentError::Config(format!("{step}: fraction = {f} is not within [0, 1]"))),
    }
}

impl VfieldAugment {
    /// The step for `bank`, deforming the objects of the bank's class among `class_names` (the detector's).
    ///
    /// # Errors
    /// [`AugmentError::Config`] when the detector does not detect the bank's class or the fraction is not within
    /// `[0, 1]`.
    pub fn new(
        bank: Arc<FieldBank>,
        class_names: &[String],
        fraction: Option<f64>,
        source: &Path,
    ) -> Result<Self, AugmentError> {
        let want = &bank.meta().class;
        let Some(class) = class_names.iter().position(|c| c.eq_ignore_ascii_case(want)) else {
            return Err(AugmentError::Config(format!(
                "vfield: the bank {} deforms `{want}`, which is not a detected class ({class_names:?})",
                source.display()
            )));
        };
        let policy = ScenePolicy { objects: object_policy("vfield", fraction)?, origin: Point3::origin() };
        Ok(Self { bank, class, policy, source: source.to_path_buf() })
    }

    /// Loads the bank at `path` (every check of [`FieldBank::load`]).
    ///
    /// # Errors
    /// [`AugmentError::Bank`] naming the file, or those of [`VfieldAugment::new`].
    pub fn load(path: &Path, class_names: &[String], fraction: Option<f64>) -> Result<Self, AugmentError> {
        let bank = FieldBank::load(path).map_err(|source| AugmentError::Bank { frame: None, source })?;
        Self::new(Arc::new(bank), class_names, fraction, path)
    }

    /// The bank.
    #[must_use]
    pub fn bank(&self) -> &FieldBank {
        &self.bank
    }

    /// Where the bank came from (for logs).
    #[must_use]
    pub fn source(&self) -> &Path {
        &self.source
    }
}

impl SceneAugment for VfieldAugment {
    fn name(&self) -> &str {
        "vfield"
    }

    fn apply(&self, sample: &mut Sample, rng: &mut SplitMix64) -> Result<(), AugmentError> {
        let eligible: Vec<bool> = sample.classes.iter().map(|&c| c == self.class).collect();
        self.bank
            .deform_scene(&mut sample.points, &sample.boxes, &eligible, &self.policy, rng)
            .map_err(|source| AugmentError::Bank { frame: Some(sample.id.clone()), source })?;
        Ok(())
    }
}
