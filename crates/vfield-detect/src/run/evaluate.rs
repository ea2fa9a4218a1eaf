//! Batched inference over labelled frames and their AP through vfield-eval: the KITTI camera-frame evaluation when
//! every frame has calibration and an image size, the LiDAR-frame "all" / range evaluation otherwise.

use std::collections::BTreeMap;

use crashd_io::Object;
use vfield_eval::{ClassSpec, EvalConfig, EvalFrame, EvalObject, Evaluation};
use vfield_geom::Box3;

use crate::data::LabelledFrame;
use crate::detector::{DetectError, Detector, PointBatch};
use crate::post::nms::Detection;

/// Errors of evaluating detections.
#[derive(Debug, thiserror::Error)]
pub enum EvaluateError {
    /// A detection or label names a class index the detector does not have.
    #[error("class index {class} is not one of the detector's classes {names:?}")]
    UnknownClass {
        /// The index.
        class: usize,
        /// The detector's classes.
        names: Vec<String>,
    },
    /// The evaluator refused the input.
    #[error(transparent)]
    Eval(#[from] vfield_eval::EvalError),
}

/// The name of class index `class`.
///
/// # Errors
/// [`EvaluateError::UnknownClass`].
pub fn class_name(class_names: &[String], class: usize) -> Result<&str, EvaluateError> {
    class_names
        .get(class)
        .map(String::as_str)
        .ok_or_else(|| EvaluateError::UnknownClass { class, names: class_names.to_vec() })
}

/// Runs [`Detector::predict`] over `frames` in batches of `batch_size`.
///
/// # Errors
/// The detector's.
pub fn predict_frames(
    model: &dyn Detector,
    frames: &[LabelledFrame],
    batch_size: usize,
) -> Result<Vec<Vec<Detection>>, DetectError> {
    let mut out = Vec::with_capacity(frames.len());
    for chunk in frames.chunks(batch_size.max(1)) {
        let points: Vec<Vec<[f32; 4]>> = chunk.iter().map(|f| f.sample.points.clone()).collect();
        out.extend(model.predict(&PointBatch::new(&points))?);
    }
    Ok(out)
}

/// A detection as a KITTI label object (camera box, alpha and the 2D box from the rig, clipped to the image).
///
/// # Errors
/// [`EvaluateError::UnknownClass`] for a class index outside `class_names`.
pub fn detection_object(d: &Detection, class_names: &[String], frame: &LabelledFrame) -> Result<Object, EvaluateError> {
    let calib = frame.calib.unwrap_or_else(crashd_io::Calib::nominal_kitti);
    let name = class_name(class_names, d.class)?;
    let (w, h) = frame.image_size.unwrap_or(crashd_io::kitti::DEFAULT_IMAGE_SIZE);
    let size = Some((f64::from(w), f64::from(h)));
    Ok(Object::from_lidar_box(name, &d.box3, &calib.rig(), size, Some(f64::from(d.score))))
}

/// Whether the frames support the KITTI difficulty levels: calibration everywhere (the image size defaults to
/// KITTI's 1242 x 375 where `image_2` is absent, as in the simulator's sets).
#[must_use]
pub fn has_camera(frames: &[LabelledFrame]) -> bool {
    !frames.is_empty() && frames.iter().all(|f| f.calib.is_some())
}

/// Evaluation frames from detections. With `camera`, ground truth is the label files' (DontCare and Van
/// included) and detections are projected like KITTI result files; without, both sides are LiDAR boxes.
///
/// # Errors
/// [`EvaluateError::UnknownClass`] for a class index outside `class_names`.
pub fn eval_frames(
    frames: &[LabelledFrame],
    dets: &[Vec<Detection>],
    class_names: &[String],
    camera: bool,
) -> Result<Vec<EvalFrame>, EvaluateError> {
    frames
        .iter()
        .zip(dets)
        .map(|(f, d)| {
            let (gt, dt) = if camera {
                let dt: Result<Vec<EvalObject>, EvaluateError> =
                    d.iter().map(|x| Ok(EvalObject::from_label(&detection_object(x, class_names, f)?, true))).collect();
                (f.objects.iter().map(|o| EvalObject::from_label(o, true)).collect(), dt?)
            } else {
                let lidar = |c: usize, b: Box3, score: f64| -> Result<EvalObject, EvaluateError> {
                    Ok(EvalObject::from_lidar_box(class_name(class_names, c)?, b, score))
                };
                let gt: Result<Vec<_>, _> =
                    f.sample.boxes.iter().zip(&f.sample.classes).map(|(b, c)| lidar(*c, *b, 0.0)).collect();
                let dt: Result<Vec<_>, _> = d.iter().map(|x| lidar(x.class, x.box3, f64::from(x.score))).collect();
                (gt?, dt?)
            };
            Ok(EvalFrame { id: f.sample.id.clone(), gt, dt, groups: Vec::new() })
        })
        .collect()
}

/// AP of detections: KITTI R40 / R11 per class, metric and difficulty. `iou` overrides the BEV / 3D overlap
/// threshold of every class (`None`: KITTI's, 0.7 for cars).
///
/// # Errors
/// [`EvaluateError`]: an unknown class index, or the evaluator's own error.
pub fn evaluate(
    frames: &[LabelledFrame],
    dets: &[Vec<Detection>],
    class_names: &[String],
    iou: Option<f64>,
) -> Result<Evaluation, EvaluateError> {
    let camera = has_camera(frames);
    let classes: Vec<ClassSpec> = class_names
        .iter()
        .map(|c| match iou {
            Some(v) => ClassSpec::with_3d_iou(c, v),
            None => ClassSpec::kitti(c),
        })
        .collect();
    let cfg = if camera { EvalConfig::kitti(classes) } else { EvalConfig::without_2d(classes) };
    Ok(vfield_eval::evaluate(&eval_frames(frames, dets, class_names, camera)?, &cfg)?)
}

/// `class/metric/difficulty/R40` (and `R11`) -> AP, for metrics files.
#[must_use]
pub fn summary(e: &Evaluation) -> BTreeMap<String, f64> {
    let mut m = BTreeMap::new();
    for r in &e.rows {
        let key = format!("{}/{}/{}", r.class, r.metric.name(), r.difficulty.name());
        m.insert(format!("{key}/R40"), r.ap_r40);
        m.insert(format!("{key}/R11"), r.ap_r11);
    }
    m
}
