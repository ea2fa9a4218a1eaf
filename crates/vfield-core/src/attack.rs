//! Attacks with a bank: every deformable object of a split deformed by the field of its group (a variant drawn
//! per object from a seed, or one variant for all), the detector's predictions on the deformed frames, and the
//! attack success rate against its predictions on the clean ones (vfield-eval's ASR, Tu et al.'s definition).

use vfield_bank::FieldBank;
use vfield_detect::run::evaluate::{EvaluateError, eval_frames, predict_frames};
use vfield_detect::{DetectError, Detection, Detector, LabelledFrame};
use vfield_geom::VectorField;
use vfield_geom::rng::SplitMix64;

use crate::scenes::Scene;

/// Errors of an attack.
#[derive(Debug, thiserror::Error)]
pub enum AttackError {
    /// The detector.
    #[error(transparent)]
    Detect(#[from] DetectError),
    /// Turning detections into evaluation frames.
    #[error(transparent)]
    Evaluate(#[from] EvaluateError),
    /// The ASR.
    #[error(transparent)]
    Eval(#[from] vfield_eval::EvalError),
    /// A field that does not fit.
    #[error("field: {0}")]
    Field(#[from] vfield_geom::FieldError),
    /// The bank.
    #[error(transparent)]
    Bank(#[from] vfield_bank::BankError),
}

/// The ASR result (vfield-eval's).
pub type Asr = vfield_eval::asr::AsrResult;

/// The frames of `frames` with each scene's targets deformed by `fields[group]`.
///
/// # Errors
/// [`AttackError::Field`].
pub fn deformed_frames(
    frames: &[LabelledFrame],
    scenes: &[Scene],
    fields: &[VectorField],
) -> Result<Vec<LabelledFrame>, AttackError> {
    frames
        .iter()
        .zip(scenes)
        .map(|(f, s)| {
            let d = s.displacements(fields)?;
            let mut out = f.clone();
            for (p, m) in out.sample.points.iter_mut().zip(d.chunks_exact(3)) {
                p[0] += m[0];
                p[1] += m[1];
                p[2] += m[2];
            }
            Ok(out)
        })
        .collect()
}

/// ASR of `fields` (one per group) on `frames` against the detector's `clean` predictions there.
///
/// # Errors
/// [`AttackError`].
pub fn asr_of(
    detector: &dyn Detector,
    frames: &[LabelledFrame],
    scenes: &[Scene],
    fields: &[VectorField],
    clean: &[Vec<Detection>],
    class: &str,
    batch_size: usize,
) -> Result<Asr, AttackError> {
    let deformed = deformed_frames(frames, scenes, fields)?;
    let dets = predict_frames(detector, &deformed, batch_size)?;
    asr_between(detector, frames, clean, &dets, class)
}

/// ASR of the detections `deformed` against `clean` on `frames` (3D IoU > 0.7, score > 0.1, the class's ground
/// truth of the clean frames).
///
/// # Errors
/// [`AttackError`].
pub fn asr_between(
    detector: &dyn Detector,
    frames: &[LabelledFrame],
    clean: &[Vec<Detection>],
    deformed: &[Vec<Detection>],
    class: &str,
) -> Result<Asr, AttackError> {
    let names = detector.class_names();
    let a = eval_frames(frames, clean, &names, false)?;
    let b = eval_frames(frames, deformed, &names, false)?;
    let spec = vfield_eval::asr::AsrSpec { class: class.to_string(), ..vfield_eval::asr::AsrSpec::default() };
    Ok(vfield_eval::asr::attack_success_rate(&a, &b, &spec)?)
}

/// Which variant deforms each object in [`attack_with_bank`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VariantChoice {
    /// Drawn per object from this seed.
    Seeded(u64),
    /// This variant for every object.
    Fixed(usize),
}

/// Every frame of `frames` with each object of the bank's class (at least `min_points` points) deformed by a
/// field of its group: what `vfield attack` predicts on. Returns the deformed frames and, per frame, the
/// `(object, group, variant)` of each deformed object.
///
/// # Errors
/// [`AttackError::Bank`].
#[allow(clippy::type_complexity)]
pub fn attack_with_bank(
    bank: &FieldBank,
    frames: &[LabelledFrame],
    class: usize,
    choice: VariantChoice,
    origin: &nalgebra::Point3<f64>,
) -> Result<(Vec<LabelledFrame>, Vec<Vec<(usize, usize, usize)>>), AttackError> {
    let n = bank.variants();
    let mut out = Vec::with_capacity(frames.len());
    let mut applied = Vec::with_capacity(frames.len());
    for (fi, f) in frames.iter().enumerate() {
        let mut g = f.clone();
        let mut rng = match choice {
            VariantChoice::Seeded(s) => SplitMix64::new(s ^ (fi as u64).wrapping_mul(0x9E37_79B9)),
            VariantChoice::Fixed(_) => SplitMix64::new(0),
        };
        let targets = crate::scenes::eligible(&f.sample, class, bank.meta().min_points);
        let mut done = Vec::new();
        for (i, idx) in targets {
            let b = f.sample.boxes[i];
            let group = bank.group_of(&b, origin, idx.len());
            let variant = match choice {
                VariantChoice::Seeded(_) => rng.below(n),
                VariantChoice::Fixed(v) => v,
            };
            bank.deform_object(&mut g.sample.points, &b, group, variant, origin, Some(&idx))?;
            done.push((i, group, variant));
        }
        out.push(g);
        applied.push(done);
    }
    Ok((out, applied))
}
