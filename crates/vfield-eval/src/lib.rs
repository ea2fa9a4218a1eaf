//! # vfield-eval
//!
//! KITTI object evaluation with the devkit's semantics, exact against the widely used Python evaluator, plus what
//! 3D-VField needs beyond KITTI: "all" difficulty and range bins for data without 2D boxes, the CrashD breakdown,
//! TP / FP / FN counts, the attack success rate (ASR), and reports (Markdown, JSON, PR-curve PNGs, per-frame lists).
//!
//! ## Modules
//! - [`object`]: the evaluator's own input ([`EvalObject`], [`EvalFrame`]) and the camera -> evaluation frame map.
//! - [`config`]: metrics, difficulties, classes and IoU thresholds ([`EvalConfig`]).
//! - [`devkit`]: the devkit's rules (`clean_data`, `compute_statistics_jit`, `get_thresholds`, R40 / R11).
//! - [`kitti`]: the driver ([`evaluate`], [`PreparedFrames`]) and its result ([`Evaluation`], [`ApRow`]).
//! - [`counts`]: TP / FP / FN at several IoU thresholds.
//! - [`bootstrap`]: confidence intervals of every AP over frames, and of paired differences between detectors.
//! - [`asr`]: attack success rate on clean vs deformed predictions.
//! - [`diagnose`]: where the 3D AP goes: box errors of matched detections, parameter by parameter, and oracle
//!   APs with one parameter group replaced by the ground truth's.
//! - [`breakdown`]: group labels (CrashD normal/rare x clean/crash, the 24 fine classes) and per-group AP.
//! - [`dataset`]: KITTI-format label / prediction directories -> frames.
//! - [`report`]: Markdown tables, the JSON schema, per-frame TP / FP / FN lists.
//! - [`synth`]: seeded KITTI-like sets for benches and tests.
//!
//! ## Exactness
//! Every AP equals the Python evaluator's (`mmdet3d/evaluation/functional/kitti_utils/eval.py`, the same code as
//! OpenPCDet's `kitti_object_eval_python`) on the same input: `scripts/crosscheck_eval.py` compares 144 APs per set
//! (0 difference against the unmodified reference and against its logic with an exact IoU). The one source of
//! differences is the reference's rotated IoU (`rotate_iou_gpu_eval`): it runs in `f32` with absolute coordinates
//! (errors up to about 1e-4, so a pair that close to a threshold can be matched by one evaluator only; the script
//! names every such pair), and for a box compared with itself it overflows its 16-point intersection buffer and
//! returns 0 or 1/3 at most yaws. Ours is exact `f64` and gives 1 there, so a prediction that reproduces a
//! ground-truth box exactly is a true positive here and usually a false positive there; the cross-check therefore
//! uses perturbed predictions. See `docs/EVALUATION.md`.
pub mod asr;
pub mod bootstrap;
pub mod breakdown;
pub mod config;
pub mod counts;
pub mod dataset;
pub mod devkit;
pub mod diagnose;
pub mod error;
pub mod kitti;
pub mod object;
pub mod report;
pub mod synth;

pub use config::{ClassSpec, Difficulty, EvalConfig, Metric, OptionError};
pub use error::EvalError;
pub use kitti::{ApRow, Evaluation, PreparedFrames, evaluate};
pub use object::{EvalFrame, EvalObject};
