//! The [`Deformation`] seam: anything that moves the points of one object given its box and the sensor origin (a
//! learned field, [`FieldDeformation`]; SN resizing, [`SnResize`]). The augmentation pipeline holds a list of these
//! and never needs to know which is which. A deformation gets a slice, so it cannot add or remove a point.

use std::fmt::Debug;
use std::sync::Arc;

use nalgebra::{Point3, Vector3};

use crate::box3::Box3;
use crate::field::{FieldError, FieldIndex, FieldParams, VectorField};
use crate::point::xyz_f64;
use crate::rng::SplitMix64;

/// Where the sensor is, where randomness comes from, and what the caller already knows, for one object.
#[derive(Debug)]
pub struct DeformContext<'a> {
    /// Sensor origin in the LiDAR frame (the origin for KITTI).
    pub origin: Point3<f64>,
    /// Seeded generator for deformations that sample.
    pub rng: &'a mut SplitMix64,
    /// The indices of the points inside the object's box, when the caller already has them (e.g. from
    /// [`crate::inbox::points_in_boxes`] for every object of a frame at once); `None`: the deformation scans the
    /// points itself. Indices of points outside the box (or past the slice) are ignored, so a stale list can never
    /// move a point that is not the object's.
    pub inside: Option<&'a [u32]>,
}

impl<'a> DeformContext<'a> {
    /// A context without known indices.
    pub fn new(origin: Point3<f64>, rng: &'a mut SplitMix64) -> Self {
        Self { origin, rng, inside: None }
    }
}

/// What a deformation did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DeformReport {
    /// Points whose coordinates changed.
    pub moved: usize,
    /// Largest displacement of a moved point, metres.
    pub max_displacement_m: f32,
}

impl DeformReport {
    fn record(&mut self, d: [f32; 3]) {
        if d.iter().any(|c| *c != 0.0) {
            self.moved += 1;
        }
        self.max_displacement_m = self.max_displacement_m.max((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt());
    }
}

/// Why a deformation could not be applied.
#[derive(Debug, Clone, PartialEq)]
pub enum DeformError {
    /// The field does not fit its lattice (a field of another bank, say).
    Field(FieldError),
}

impl std::fmt::Display for DeformError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Field(e) => write!(f, "vector field: {e}"),
        }
    }
}

impl std::error::Error for DeformError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Self::Field(e) => Some(e),
        }
    }
}

impl From<FieldError> for DeformError {
    fn from(e: FieldError) -> Self {
        Self::Field(e)
    }
}

/// Moves the points of one object (points are `[x, y, z, intensity]` in the LiDAR frame).
///
/// Contract: only points inside `object` (as given on entry) move, and the slice keeps its length: a
/// deformation never adds or removes a point (test-time point noise, which does, is [`crate::noise::PointNoise`],
/// not a deformation).
pub trait Deformation: Debug + Send + Sync {
    /// A short name for reports and configs.
    fn name(&self) -> &str;

    /// Applies the deformation to the points of `object` inside `points`; may update the box (resizing).
    ///
    /// # Errors
    /// [`DeformError`] when the deformation's own data do not fit (a field of another lattice).
    fn apply(
        &self,
        points: &mut [[f32; 4]],
        object: &mut Box3,
        ctx: &mut DeformContext<'_>,
    ) -> Result<DeformReport, DeformError>;
}

/// The indices among `points` inside `object` (grown by `margin`): the context's, filtered, or a scan.
fn inside_indices(points: &[[f32; 4]], object: &Box3, margin: f64, known: Option<&[u32]>) -> Vec<u32> {
    let inside = |i: usize| points.get(i).is_some_and(|p| object.contains(&xyz_f64(p), margin));
    match known {
        Some(idx) => idx.iter().copied().filter(|&i| inside(i as usize)).collect(),
        None => (0..points.len()).filter(|&i| inside(i)).map(|i| i as u32).collect(),
    }
}

/// A vector field as a [`Deformation`].
#[derive(Debug, Clone)]
pub struct FieldDeformation {
    /// The shared lattice index.
    pub index: Arc<FieldIndex>,
    /// The field.
    pub field: VectorField,
    /// How it is applied.
    pub params: FieldParams,
}

impl Deformation for FieldDeformation {
    fn name(&self) -> &str {
        "vfield"
    }

    fn apply(
        &self,
        points: &mut [[f32; 4]],
        object: &mut Box3,
        ctx: &mut DeformContext<'_>,
    ) -> Result<DeformReport, DeformError> {
        deform_with_field(&self.index, &self.field, &self.params, points, object, ctx)
    }
}

/// What [`FieldDeformation`] does, for a field held elsewhere (a bank): plans the points of `object` (the
/// context's indices when it has them) and applies `field` to them.
///
/// # Errors
/// [`DeformError::Field`] when the field does not belong to `index`'s lattice.
pub fn deform_with_field(
    index: &FieldIndex,
    field: &VectorField,
    params: &FieldParams,
    points: &mut [[f32; 4]],
    object: &Box3,
    ctx: &mut DeformContext<'_>,
) -> Result<DeformReport, DeformError> {
    // Known indices are those of the box itself: with a margin, the points just outside it must be found too.
    let plan = match ctx.inside.filter(|_| params.box_margin == 0.0) {
        None => index.plan(points, object, &ctx.origin, params),
        Some(known) => {
            let idx = inside_indices(points, object, 0.0, Some(known));
            index.plan_indices(points, &idx, object, &ctx.origin, params)
        }
    };
    let mut report = DeformReport::default();
    plan.apply_inspect(field, points, |d| report.record(d))?;
    Ok(report)
}

/// SN (statistical normalisation, Wang et al. CVPR 2020): the box grows by `delta = (dl, dw, dh)` (target mean
/// size minus source mean size) and its points are scaled with it in the box frame; the bottom stays on the ground,
/// so the centre rises by `dh / 2`. Sides are kept at least 5 cm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SnResize {
    /// `(dl, dw, dh)`, metres.
    pub delta: [f64; 3],
}

/// Smallest side SN resizing produces, metres.
const MIN_SIDE_M: f64 = 0.05;

impl SnResize {
    /// The resized box alone.
    #[must_use]
    pub fn resized_box(&self, b: &Box3) -> Box3 {
        let size = Vector3::new(
            (b.size.x + self.delta[0]).max(MIN_SIDE_M),
            (b.size.y + self.delta[1]).max(MIN_SIDE_M),
            (b.size.z + self.delta[2]).max(MIN_SIDE_M),
        );
        let mut out = *b;
        out.center.z = b.bottom_z() + 0.5 * size.z;
        out.size = size;
        out
    }

    /// Resizes `object` and the points inside it (`inside`: their indices when known, as
    /// [`DeformContext::inside`]). Cannot fail.
    pub fn resize(&self, points: &mut [[f32; 4]], object: &mut Box3, inside: Option<&[u32]>) -> DeformReport {
        let new = self.resized_box(object);
        let ratio = new.size.component_div(&object.size);
        let mut report = DeformReport::default();
        for i in inside_indices(points, object, 0.0, inside) {
            let p = &mut points[i as usize];
            let v = xyz_f64(p);
            let q = object.local_from_velo(&v);
            let w = new.velo_from_local(&Point3::new(q.x * ratio.x, q.y * ratio.y, q.z * ratio.z));
            let moved = [w.x as f32, w.y as f32, w.z as f32];
            report.record([moved[0] - p[0], moved[1] - p[1], moved[2] - p[2]]);
            p[..3].copy_from_slice(&moved);
        }
        *object = new;
        report
    }
}

impl Deformation for SnResize {
    fn name(&self) -> &str {
        "sn"
    }

    fn apply(
        &self,
        points: &mut [[f32; 4]],
        object: &mut Box3,
        ctx: &mut DeformContext<'_>,
    ) -> Result<DeformReport, DeformError> {
        Ok(self.resize(points, object, ctx.inside))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::object_points;

    #[test]
    fn field_deformation_reports_what_it_moved() {
        let (mut b, pts) = object_points();
        let params = FieldParams::default();
        let index = Arc::new(FieldIndex::new(&params).unwrap());
        let field = VectorField::random_uniform(index.lattice(), 0.3, 5);
        let expected = index.plan(&pts, &b, &Point3::origin(), &params).displacements(&field).unwrap();
        let d = FieldDeformation { index, field, params };
        let mut moved_pts = pts.clone();
        let mut rng = SplitMix64::new(0);
        let mut ctx = DeformContext::new(Point3::origin(), &mut rng);
        let r = d.apply(&mut moved_pts, &mut b, &mut ctx).unwrap();
        let max = expected.iter().map(|m| (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]).sqrt()).fold(0.0, f32::max);
        assert_eq!(r.moved, expected.iter().filter(|m| m.iter().any(|c| *c != 0.0)).count());
        assert_eq!(r.moved, 200);
        assert_eq!(r.max_displacement_m, max);
        assert_eq!(moved_pts[200], pts[200]);
        assert!(moved_pts[..200].iter().zip(&pts).any(|(a, p)| a != p));
    }

    /// Handing the deformation the in-box indices gives the same bytes as letting it scan; indices of points
    /// outside the box (the far point 200, and one past the end) are ignored.
    #[test]
    fn known_indices_give_the_same_result_and_cannot_move_other_points() {
        let (b, pts) = object_points();
        let params = FieldParams::default();
        let index = Arc::new(FieldIndex::new(&params).unwrap());
        let d = FieldDeformation { field: VectorField::random_uniform(index.lattice(), 0.3, 5), index, params };
        let sn = SnResize { delta: [0.3, 0.1, 0.2] };
        let known: Vec<u32> = (0..202).collect();
        for def in [&d as &dyn Deformation, &sn] {
            let run = |inside: Option<&[u32]>| {
                let (mut p, mut bb, mut rng) = (pts.clone(), b, SplitMix64::new(0));
                let mut ctx = DeformContext { origin: Point3::origin(), rng: &mut rng, inside };
                let r = def.apply(&mut p, &mut bb, &mut ctx).unwrap();
                (p, bb, r)
            };
            let scanned = run(None);
            assert_eq!(run(Some(&known)), scanned, "{}", def.name());
            assert_eq!(scanned.0[200], pts[200], "{}", def.name());
        }
    }

    #[test]
    fn sn_keeps_bottom_and_scales_points() {
        let (mut b, mut pts) = object_points();
        let before = b;
        let mut rng = SplitMix64::new(0);
        let mut ctx = DeformContext::new(Point3::origin(), &mut rng);
        let r = SnResize { delta: [0.4, 0.2, 0.1] }.apply(&mut pts, &mut b, &mut ctx).unwrap();
        assert_eq!(r.moved, 200);
        assert!((b.bottom_z() - before.bottom_z()).abs() < 1e-12);
        assert!((b.size.x - 4.4).abs() < 1e-12);
        assert!(pts[..200].iter().all(|p| b.contains(&xyz_f64(p), 1e-5)));
        assert_eq!(pts[200], [30.0, 0.0, 0.0, 1.0]);
    }
}
