//! The [`Detector`] seam (SPEC section 1): a differentiable forward from point clouds plus per-point displacements
//! to scored proposals, their decoding as named records, and `predict` with NMS; [`Frozen`] makes "against a
//! frozen detector" a type. Nothing in it names a dataset or an architecture.

use burn::prelude::*;
use vfield_geom::Box3;

use crate::post::nms::Detection;

/// A batch of point clouds, `[x, y, z, intensity]` in the LiDAR frame, one `Vec` per frame.
#[derive(Debug, Clone, Copy)]
pub struct PointBatch<'a> {
    /// The frames.
    pub frames: &'a [Vec<[f32; 4]>],
    /// Use the training capacity limits (pillars per frame) instead of the inference ones.
    pub training: bool,
}

impl<'a> PointBatch<'a> {
    /// An inference batch.
    #[must_use]
    pub fn new(frames: &'a [Vec<[f32; 4]>]) -> Self {
        Self { frames, training: false }
    }

    /// Total number of points (the row count of a displacement tensor).
    #[must_use]
    pub fn num_points(&self) -> usize {
        self.frames.iter().map(Vec::len).sum()
    }

    /// Offset of each frame's first point in the concatenation.
    #[must_use]
    pub fn offsets(&self) -> Vec<usize> {
        let mut acc = 0;
        self.frames
            .iter()
            .map(|f| {
                let o = acc;
                acc += f.len();
                o
            })
            .collect()
    }
}

/// Errors at the seam: what any detector can answer to a caller that drives it through [`Detector`].
#[derive(Debug, thiserror::Error)]
pub enum DetectError {
    /// The displacement tensor does not match the batch.
    #[error("displacements have shape {got:?}, the batch needs [{points}, 3]")]
    DisplacementShape {
        /// Shape given.
        got: Vec<usize>,
        /// Points in the batch.
        points: usize,
    },
    /// A tensor could not be read back to the host.
    #[error("reading the {what} back to the host: {source}")]
    Readback {
        /// Which tensor.
        what: &'static str,
        /// burn's error.
        source: burn::tensor::DataError,
    },
    /// Proposals of another batch shape, or a frame index past the batch.
    #[error("proposals of {frames} frames x {anchors} anchors do not fit this detector ({expected} anchors per frame)")]
    ProposalShape {
        /// Frames in the proposals.
        frames: usize,
        /// Anchors per frame in the proposals.
        anchors: usize,
        /// Anchors per frame of the detector.
        expected: usize,
    },
}

impl DetectError {
    /// Reads a tensor back to the host as `f32`s, naming it in the error.
    ///
    /// # Errors
    /// [`DetectError::Readback`].
    pub fn read<const D: usize>(what: &'static str, t: Tensor<D>) -> Result<Vec<f32>, Self> {
        t.into_data().convert::<f32>().try_into_vec::<f32>().map_err(|source| Self::Readback { what, source })
    }
}

/// What a forward pass proposes, before NMS: for every anchor of every frame, differentiable class logits and box
/// residuals.
#[derive(Debug, Clone)]
pub struct Proposals {
    /// Class logits `[B, A, C]`.
    pub cls_logits: Tensor<3>,
    /// Box residuals `[B, A, 7]`.
    pub box_residuals: Tensor<3>,
    /// Direction logits `[B, A, bins]`, when the detector has a direction classifier.
    pub dir_logits: Option<Tensor<3>>,
    /// For every frame, which of its points some pillar used (the others get exactly zero gradient).
    pub used_points: Vec<Vec<bool>>,
}

impl Proposals {
    /// Scores in `[0, 1]`, `[B, A, C]`, differentiable.
    #[must_use]
    pub fn scores(&self) -> Tensor<3> {
        burn::tensor::activation::sigmoid(self.cls_logits.clone())
    }

    /// The class logits of the given proposals, `[n]`, differentiable: element `i` is
    /// `cls_logits[frame, anchor, class]` of `records[i]` (what the adversarial loss puts through a softplus).
    #[must_use]
    pub fn gather_logits(&self, records: &[AnchorProposal]) -> Tensor<1> {
        let [b, a, c] = self.cls_logits.dims();
        let device = self.cls_logits.device();
        let flat = self.cls_logits.clone().reshape([b * a * c]);
        let idx: Vec<i64> = records.iter().map(|r| ((r.frame * a + r.anchor) * c + r.class) as i64).collect();
        let n = idx.len();
        flat.select(0, Tensor::<1, Int>::from_data(TensorData::new(idx, [n]), &device))
    }
}

/// One anchor's decoded proposal (host, no gradient): where it is, which class it scores best and how much.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AnchorProposal {
    /// Frame of the batch.
    pub frame: usize,
    /// Anchor index within the frame (the second axis of [`Proposals::cls_logits`]).
    pub anchor: usize,
    /// Best class.
    pub class: usize,
    /// Its score, `sigmoid(logit)`.
    pub score: f32,
    /// The decoded box, direction applied, LiDAR frame.
    pub box3: Box3,
}

/// A 3D object detector on LiDAR points.
///
/// Design note: the forward takes host point clouds and an optional displacement tensor rather than a point
/// tensor, because assigning points to pillars or voxels is discrete and happens on the host, while every
/// feature is then gathered from `points + displacements` inside the graph; gradients of anything computed
/// from [`Proposals`] therefore reach the displacements (and through them a field, an attack, a learned
/// augmentation). Points that fall in no pillar receive exactly zero gradient.
///
/// Training mode (batch statistics in batch norm, dropout) is taken only on an autodiff device by layers that are
/// not frozen. Code that optimises inputs against a fixed detector takes a [`Frozen`] detector, never a bare one.
pub trait Detector: Send + Sync {
    /// Class names, in class-index order.
    fn class_names(&self) -> Vec<String>;

    /// The device the weights live on (where callers allocate displacement tensors).
    fn device(&self) -> Device;

    /// The same detector with every parameter frozen (no gradient) and every layer in inference behaviour
    /// (running statistics, no dropout), whatever the device. [`Frozen::new`] calls it.
    #[must_use]
    fn freeze(self) -> Self
    where
        Self: Sized;

    /// Whether [`Self::freeze`] holds: no layer would take its training behaviour and no parameter requires a
    /// gradient.
    fn is_frozen(&self) -> bool;

    /// The differentiable forward. `displacements`, when given, is `[batch.num_points(), 3]` on the detector's
    /// device (possibly requiring gradient) and is added to the points, frames concatenated in order.
    ///
    /// # Errors
    /// [`DetectError::DisplacementShape`] when the displacements do not match the batch.
    fn forward(&self, batch: &PointBatch<'_>, displacements: Option<Tensor<2>>) -> Result<Proposals, DetectError>;

    /// Every anchor proposal of every frame whose best score is at least `min_score`, decoded on the host (no
    /// gradient), in frame then anchor order; [`Proposals::gather_logits`] gives their differentiable logits.
    ///
    /// # Errors
    /// [`DetectError::Readback`], or [`DetectError::ProposalShape`] for proposals of another detector.
    fn decode_all(&self, proposals: &Proposals, min_score: f32) -> Result<Vec<AnchorProposal>, DetectError>;

    /// Detections after score threshold, decoding and rotated BEV NMS, one list per frame.
    ///
    /// # Errors
    /// As [`Self::forward`], plus [`DetectError::Readback`].
    fn predict(&self, batch: &PointBatch<'_>) -> Result<Vec<Vec<Detection>>, DetectError>;
}

/// A detector that cannot be trained by mistake: built only by [`Frozen::new`], which freezes it, and giving
/// no mutable access to it. Its forward uses running statistics and leaves them unchanged, and no parameter
/// gets a gradient, while the displacements still do on an autodiff device (`tests/frozen.rs`).
#[derive(Debug, Clone)]
pub struct Frozen<D>(D);

impl<D: Detector> Frozen<D> {
    /// Freezes `detector` (see [`Detector::freeze`]).
    #[must_use]
    pub fn new(detector: D) -> Self {
        Self(detector.freeze())
    }

    /// The frozen detector, read-only.
    #[must_use]
    pub fn get(&self) -> &D {
        &self.0
    }
}

impl<D: Detector> Detector for Frozen<D> {
    fn class_names(&self) -> Vec<String> {
        self.0.class_names()
    }

    fn device(&self) -> Device {
        self.0.device()
    }

    fn freeze(self) -> Self {
        self
    }

    fn is_frozen(&self) -> bool {
        self.0.is_frozen()
    }

    fn forward(&self, batch: &PointBatch<'_>, displacements: Option<Tensor<2>>) -> Result<Proposals, DetectError> {
        self.0.forward(batch, displacements)
    }

    fn decode_all(&self, proposals: &Proposals, min_score: f32) -> Result<Vec<AnchorProposal>, DetectError> {
        self.0.decode_all(proposals, min_score)
    }

    fn predict(&self, batch: &PointBatch<'_>) -> Result<Vec<Vec<Detection>>, DetectError> {
        self.0.predict(batch)
    }
}
