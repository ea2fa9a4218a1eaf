//! Planning and applying a deformation: an object's [`BoxFrame`], the points inside its box, [`FieldIndex::plan`]
//! and its variants, and the reusable [`DeformPlan`] (point indices, roots, weights, rays: all a differentiable
//! implementation needs) that applies any field of the lattice.

use nalgebra::{Point3, Vector3};

use super::params::{Aggregation, FieldError, FieldParams, Slide};
use super::{FieldIndex, VectorField, two};
use crate::box3::Box3;
use crate::point::{PointXyz, xyz_f64};

/// An object's box frame with its rotation and scale precomputed (one `sin_cos` per object, not per point).
#[derive(Debug, Clone, Copy)]
pub(super) struct BoxFrame {
    center: Point3<f64>,
    cos: f64,
    sin: f64,
    /// `B_o.size / b.size` per axis (0 for a degenerate side).
    scale: [f64; 3],
}

impl BoxFrame {
    pub(super) fn new(b: &Box3, default_box: [f64; 3]) -> Self {
        let (sin, cos) = b.yaw.sin_cos();
        let r = |side: f64, bo: f64| if side > 0.0 { bo / side } else { 0.0 };
        Self {
            center: b.center,
            cos,
            sin,
            scale: [r(b.size.x, default_box[0]), r(b.size.y, default_box[1]), r(b.size.z, default_box[2])],
        }
    }

    #[inline]
    pub(super) fn local(&self, p: &Point3<f64>) -> Point3<f64> {
        let d = p - self.center;
        Point3::new(self.cos * d.x + self.sin * d.y, -self.sin * d.x + self.cos * d.y, d.z)
    }

    #[inline]
    pub(super) fn normalise(&self, q: &Point3<f64>) -> [f32; 3] {
        [(q.x * self.scale[0]) as f32, (q.y * self.scale[1]) as f32, (q.z * self.scale[2]) as f32]
    }
}

/// The points of `points` inside `object` grown by `margin`, with their LiDAR and box-local coordinates.
fn points_inside<'a, P: PointXyz>(
    points: &'a [P],
    frame: &'a BoxFrame,
    object: &Box3,
    margin: f64,
) -> impl Iterator<Item = (u32, Point3<f64>, Point3<f64>)> + 'a {
    let half = object.size * 0.5 + Vector3::repeat(margin);
    points.iter().enumerate().filter_map(move |(i, p)| {
        let v = xyz_f64(p);
        let q = frame.local(&v);
        (q.x.abs() <= half.x && q.y.abs() <= half.y && q.z.abs() <= half.z).then_some((i as u32, v, q))
    })
}

/// What [`FieldIndex::plan`] found, reusable with any field of the same lattice and by a differentiable
/// implementation (it holds the whole geometry: which points, which roots, which weights, which rays).
#[derive(Debug, Clone, PartialEq)]
pub struct DeformPlan {
    /// Neighbours per point (the effective k).
    pub k: usize,
    /// Indices into the frame's point slice of the points inside the box, ascending.
    pub point_indices: Vec<u32>,
    /// Root indices, `k` per planned point, nearest first.
    pub neighbours: Vec<u32>,
    /// Aggregation weights, `k` per planned point, matching `neighbours`.
    pub weights: Vec<f32>,
    /// Unit view ray per planned point in the sensor frame; zero for a point at the sensor origin.
    pub rays: Vec<[f32; 3]>,
    /// `cos(yaw), sin(yaw)` of the object: vectors go to the sensor frame with `R(yaw)`.
    pub cos_sin_yaw: [f32; 2],
    /// Project on the ray.
    pub ray_constraint: bool,
    /// Which way along the ray points may move.
    pub slide: Slide,
    /// Bound on `|m|_2`.
    pub eps: f32,
    /// Whether the bound on `|m|_2` applies.
    pub clamp: bool,
}

impl FieldIndex {
    /// Maps a LiDAR point into the `B_o` frame of `object`.
    #[must_use]
    pub fn normalise(&self, object: &Box3, p: &Point3<f64>) -> [f32; 3] {
        BoxFrame::new(object, self.lattice.default_box).normalise(&object.local_from_velo(p))
    }

    /// Plans the deformation of the points of `points` that lie in `object` (grown by `params.box_margin`),
    /// seen from a sensor at `origin`.
    #[must_use]
    pub fn plan<P: PointXyz>(
        &self,
        points: &[P],
        object: &Box3,
        origin: &Point3<f64>,
        params: &FieldParams,
    ) -> DeformPlan {
        let frame = BoxFrame::new(object, self.lattice.default_box);
        let inside = points_inside(points, &frame, object, params.box_margin);
        self.plan_from(inside, &frame, object, origin, params)
    }

    /// Like [`Self::plan`] for points already known to belong to the object (e.g. from
    /// [`crate::inbox::points_in_boxes`]); indices outside `points` are skipped.
    #[must_use]
    pub fn plan_indices<P: PointXyz>(
        &self,
        points: &[P],
        indices: &[u32],
        object: &Box3,
        origin: &Point3<f64>,
        params: &FieldParams,
    ) -> DeformPlan {
        let frame = BoxFrame::new(object, self.lattice.default_box);
        let it = indices.iter().filter_map(|&i| {
            let v = xyz_f64(points.get(i as usize)?);
            Some((i, v, frame.local(&v)))
        });
        self.plan_from(it, &frame, object, origin, params)
    }

    fn plan_from(
        &self,
        points: impl Iterator<Item = (u32, Point3<f64>, Point3<f64>)>,
        frame: &BoxFrame,
        object: &Box3,
        origin: &Point3<f64>,
        params: &FieldParams,
    ) -> DeformPlan {
        // `plan` filters a whole frame: its lower size hint is 0, its upper the frame. Start from a car's worth.
        let (lo, hi) = points.size_hint();
        let cap = lo.max(hi.unwrap_or(0).min(4096));
        let k = params.effective_k().min(self.lattice.len());
        let mut plan = DeformPlan {
            k,
            point_indices: Vec::with_capacity(cap),
            neighbours: Vec::with_capacity(cap * k),
            weights: Vec::with_capacity(cap * k),
            rays: Vec::with_capacity(cap),
            cos_sin_yaw: [1.0, 0.0],
            ray_constraint: params.ray_constraint,
            slide: params.slide,
            eps: params.eps as f32,
            clamp: params.clamp,
        };
        self.plan_into(points, frame, object, origin, params, &mut plan);
        plan
    }

    /// Fills `plan` (its buffers are cleared and reused, so a loop over many objects allocates once).
    fn plan_into(
        &self,
        points: impl Iterator<Item = (u32, Point3<f64>, Point3<f64>)>,
        frame: &BoxFrame,
        object: &Box3,
        origin: &Point3<f64>,
        params: &FieldParams,
        plan: &mut DeformPlan,
    ) {
        let k = params.effective_k().min(self.lattice.len());
        let DeformPlan { point_indices, neighbours, weights, rays, .. } = plan;
        point_indices.clear();
        neighbours.clear();
        weights.clear();
        rays.clear();
        if k <= 2 {
            self.plan_two_into(points, frame, origin, params.aggregation, k, plan);
        } else {
            let mut found = Vec::with_capacity(k);
            for (i, p, local) in points {
                point_indices.push(i);
                // The offset in f64 (an origin far from the points must not cost precision), the normalisation
                // in f32 (the ray is stored in f32 anyway).
                let d: Vector3<f64> = p - origin;
                rays.push(two::unit([d.x as f32, d.y as f32, d.z as f32]));
                self.nearest_roots(frame.normalise(&local), k, &mut found);
                push_weights(params.aggregation, k, &found, neighbours, weights);
            }
        }
        let (s, c) = object.yaw.sin_cos();
        plan.k = k;
        plan.cos_sin_yaw = [c as f32, s as f32];
        plan.ray_constraint = params.ray_constraint;
        plan.slide = params.slide;
        plan.eps = params.eps as f32;
        plan.clamp = params.clamp;
    }

    /// Plans and applies `field` to the points of one object in place; returns the plan it used.
    ///
    /// # Errors
    /// [`FieldError::LengthMismatch`] when the field does not belong to this lattice.
    pub fn deform<P: PointXyz>(
        &self,
        field: &VectorField,
        points: &mut [P],
        object: &Box3,
        origin: &Point3<f64>,
        params: &FieldParams,
    ) -> Result<DeformPlan, FieldError> {
        self.check(field)?;
        let plan = self.plan(points, object, origin, params);
        plan.apply(field, points)?;
        Ok(plan)
    }

    /// [`Self::deform`] writing its plan into `plan`, whose buffers are reused: the form for a loader that
    /// deforms many objects (no allocation once the buffers have grown).
    ///
    /// # Errors
    /// [`FieldError::LengthMismatch`] when the field does not belong to this lattice.
    pub fn deform_reusing<P: PointXyz>(
        &self,
        field: &VectorField,
        points: &mut [P],
        object: &Box3,
        origin: &Point3<f64>,
        params: &FieldParams,
        plan: &mut DeformPlan,
    ) -> Result<(), FieldError> {
        self.check(field)?;
        let frame = BoxFrame::new(object, self.lattice.default_box);
        let inside = points_inside(points, &frame, object, params.box_margin);
        self.plan_into(inside, &frame, object, origin, params, plan);
        plan.apply(field, points)
    }

    fn check(&self, field: &VectorField) -> Result<(), FieldError> {
        if field.vectors.len() == self.lattice.len() {
            Ok(())
        } else {
            Err(FieldError::LengthMismatch { vectors: field.vectors.len(), roots: self.lattice.len() })
        }
    }
}

/// `R(yaw) sum_j w_j v_j`: the weighted sum in the object frame, then one rotation (R is linear). In f32 for the
/// forward, in f64 (from the same f32 inputs) for the adjoint's recomputation.
#[inline]
fn rotated_sum<T: Real>(v: &[[f32; 3]], nb: &[u32], w: &[f32], c: T, s: T) -> [T; 3] {
    let mut a = [T::default(); 3];
    for (&r, &wj) in nb.iter().zip(w) {
        let vj = v[r as usize];
        let wj = T::from(wj);
        a[0] = a[0] + wj * T::from(vj[0]);
        a[1] = a[1] + wj * T::from(vj[1]);
        a[2] = a[2] + wj * T::from(vj[2]);
    }
    [c * a[0] - s * a[1], s * a[0] + c * a[1], a[2]]
}

/// The ray step of one point's displacement `m` (unit ray `u`; `pass`: whether the slide keeps the component
/// along the ray): with the ray constraint `d u`, `d = m . u`, or 0 where the slide clips it; without it `m`, less
/// `d u` where the slide clips it. Per point the step is the symmetric matrix `u u^T`, 0, `I` or `I - u u^T`, so
/// the same function takes a gradient back through it.
#[inline]
fn ray_step<T: Real>(m: [T; 3], u: [T; 3], ray_constraint: bool, pass: bool) -> [T; 3] {
    if pass && !ray_constraint {
        return m;
    }
    let dot = m[0] * u[0] + m[1] * u[1] + m[2] * u[2];
    if ray_constraint {
        let d = if pass { dot } else { T::default() };
        [d * u[0], d * u[1], d * u[2]]
    } else {
        [m[0] - dot * u[0], m[1] - dot * u[1], m[2] - dot * u[2]]
    }
}

/// f32 or f64, for the steps the forward and the adjoint share.
trait Real:
    Copy + Default + From<f32> + std::ops::Add<Output = Self> + std::ops::Sub<Output = Self> + std::ops::Mul<Output = Self>
{
}
impl Real for f32 {}
impl Real for f64 {}

/// Whether `slide` keeps the component along the ray of the displacement `m()` (f32, as the forward computes it;
/// `m` is not called for [`Slide::Both`], which keeps every point).
#[inline]
fn passes(slide: Slide, m: impl FnOnce() -> [f32; 3], u: [f32; 3]) -> bool {
    slide == Slide::Both || {
        let m = m();
        slide.passes(f64::from(m[0] * u[0] + m[1] * u[1] + m[2] * u[2]))
    }
}

#[inline]
pub(super) fn push_weights(
    aggregation: Aggregation,
    k: usize,
    found: &[(u32, f32)],
    neighbours: &mut Vec<u32>,
    weights: &mut Vec<f32>,
) {
    let kf = k as f32;
    // A lattice always has at least k roots (k is clamped), so `found` has k entries.
    let found = &found[..k.min(found.len())];
    neighbours.extend(found.iter().map(|f| f.0));
    match aggregation {
        Aggregation::Nearest | Aggregation::Sum => weights.extend(found.iter().map(|_| 1.0)),
        Aggregation::Average => weights.extend(found.iter().map(|_| 1.0 / kf)),
        Aggregation::DistanceLiteral => weights.extend(found.iter().map(|f| f.1 / kf)),
        Aggregation::InverseDistance => {
            let inv: f32 = found.iter().map(|&(_, d)| 1.0 / d.max(1e-6)).sum();
            weights.extend(found.iter().map(|&(_, d)| (1.0 / d.max(1e-6)) / inv));
        }
    }
}

impl DeformPlan {
    /// Number of points the plan moves (those inside the box).
    #[must_use]
    pub fn len(&self) -> usize {
        self.point_indices.len()
    }

    /// Whether the box holds no point.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.point_indices.is_empty()
    }

    /// The displacement `m_i` of every planned point for `field`, in the sensor frame.
    ///
    /// # Errors
    /// [`FieldError::LengthMismatch`] when a neighbour index lies outside the field.
    pub fn displacements(&self, field: &VectorField) -> Result<Vec<[f32; 3]>, FieldError> {
        let mut out = Vec::with_capacity(self.len());
        self.for_each_displacement(field, |_, m| out.push(m))?;
        Ok(out)
    }

    /// Adds the displacements of `field` to `points` (the slice the plan was made on).
    ///
    /// # Errors
    /// [`FieldError::LengthMismatch`] when the field or the points do not fit the plan.
    pub fn apply<P: PointXyz>(&self, field: &VectorField, points: &mut [P]) -> Result<(), FieldError> {
        self.apply_inspect(field, points, |_| {})
    }

    /// [`Self::apply`], also handing each displacement to `seen` (for statistics without a second pass).
    pub(crate) fn apply_inspect<P: PointXyz>(
        &self,
        field: &VectorField,
        points: &mut [P],
        mut seen: impl FnMut([f32; 3]),
    ) -> Result<(), FieldError> {
        if let Some(&last) = self.point_indices.last()
            && last as usize >= points.len()
        {
            return Err(FieldError::LengthMismatch { vectors: points.len(), roots: last as usize + 1 });
        }
        self.for_each_displacement(field, |i, m| {
            let p = &mut points[self.point_indices[i] as usize];
            let [x, y, z] = p.xyz();
            p.set_xyz([x + m[0], y + m[1], z + m[2]]);
            seen(m);
        })
    }

    fn for_each_displacement(&self, field: &VectorField, mut f: impl FnMut(usize, [f32; 3])) -> Result<(), FieldError> {
        let v = &field.vectors;
        if let Some(&max) = self.neighbours.iter().max()
            && max as usize >= v.len()
        {
            return Err(FieldError::LengthMismatch { vectors: v.len(), roots: max as usize + 1 });
        }
        let [c, s] = self.cos_sin_yaw;
        let k = self.k.max(1);
        let rows = self.neighbours.chunks_exact(k).zip(self.weights.chunks_exact(k));
        for (i, (u, (nb, w))) in self.rays.iter().zip(rows).enumerate() {
            let m = rotated_sum(v, nb, w, c, s);
            let mut m = ray_step(m, *u, self.ray_constraint, passes(self.slide, || m, *u));
            // Compare squares first: most displacements are inside the bound and need no square root.
            let n2 = m[0] * m[0] + m[1] * m[1] + m[2] * m[2];
            if self.clamp && n2 > self.eps * self.eps && n2 > 0.0 {
                let r = self.eps / n2.sqrt();
                m = [m[0] * r, m[1] * r, m[2] * r];
            }
            f(i, m);
        }
        Ok(())
    }
    /// The vector-Jacobian product of [`Self::displacements`]: given `grad_m[i] = dL/dm_i` for every planned point
    /// (in plan order), adds `dL/dv` to `grad_field` (3 per root, f64). Per point, backwards through the steps:
    /// the clamp (`J = eps / |m| (I - m^ m^T)` where it rescaled, `I` elsewhere), the ray projection (`u u^T`, or
    /// where a one-sided [`Slide`] clipped the point, 0 projected and `I - u u^T` unprojected),
    /// the rotation (`R(yaw)^T`), and the aggregation weights (`w_j` to each neighbour root `j`).
    ///
    /// # Errors
    /// [`FieldError::LengthMismatch`] when `grad_m` has another length than the plan, or the field or
    /// `grad_field` do not fit its roots.
    pub fn vjp(&self, field: &VectorField, grad_m: &[[f32; 3]], grad_field: &mut [f64]) -> Result<(), FieldError> {
        if grad_m.len() != self.len() {
            return Err(FieldError::LengthMismatch { vectors: grad_m.len(), roots: self.len() });
        }
        if grad_field.len() != 3 * field.vectors.len() {
            return Err(FieldError::LengthMismatch { vectors: grad_field.len() / 3, roots: field.vectors.len() });
        }
        let [c, s] = self.cos_sin_yaw.map(f64::from);
        let k = self.k.max(1);
        if let Some(&max) = self.neighbours.iter().max()
            && max as usize >= field.vectors.len()
        {
            return Err(FieldError::LengthMismatch { vectors: field.vectors.len(), roots: max as usize + 1 });
        }
        let rows = self.neighbours.chunks_exact(k).zip(self.weights.chunks_exact(k));
        let [c32, s32] = self.cos_sin_yaw;
        for ((u32, (nb, w)), g) in self.rays.iter().zip(rows).zip(grad_m) {
            let u = u32.map(f64::from);
            let mut g = g.map(f64::from);
            // The pre-clamp displacement m1 (recomputed: the forward kept only the result), with the side's
            // decision exactly as the forward made it (in f32), so that both clip the same points.
            let pass = passes(self.slide, || rotated_sum(&field.vectors, nb, w, c32, s32), *u32);
            let m1 = ray_step(rotated_sum(&field.vectors, nb, w, c, s), u, self.ray_constraint, pass);
            let n2 = m1[0] * m1[0] + m1[1] * m1[1] + m1[2] * m1[2];
            let eps = f64::from(self.eps);
            if self.clamp && n2 > eps * eps && n2 > 0.0 {
                let n = n2.sqrt();
                let h = [m1[0] / n, m1[1] / n, m1[2] / n];
                let hg = h[0] * g[0] + h[1] * g[1] + h[2] * g[2];
                g = [(g[0] - h[0] * hg) * eps / n, (g[1] - h[1] * hg) * eps / n, (g[2] - h[2] * hg) * eps / n];
            }
            // Backwards through the ray step: the same symmetric map.
            let g = ray_step(g, u, self.ray_constraint, pass);
            let ga = [c * g[0] + s * g[1], -s * g[0] + c * g[1], g[2]];
            for (&r, &wj) in nb.iter().zip(w) {
                let o = 3 * r as usize;
                for d in 0..3 {
                    grad_field[o + d] += f64::from(wj) * ga[d];
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn radial_vector_moves_point_along_ray() {
        // Car straight ahead at 10 m, every vector pointing +x (away from the sensor): points move by +eps-ish
        // along their rays.
        let params = FieldParams { aggregation: Aggregation::Average, ..FieldParams::default() };
        let idx = FieldIndex::new(&params).unwrap();
        let field = VectorField { vectors: vec![[0.1, 0.0, 0.0]; idx.lattice().len()] };
        let b = Box3::new([10.0, 0.0, 0.0], [3.9, 1.6, 1.56], 0.0);
        let mut pts = vec![[8.05f32, 0.0, 0.0, 0.5], [8.05, 0.5, -0.5, 0.2], [30.0, 0.0, 0.0, 1.0]];
        let before = pts.clone();
        let plan = idx.deform(&field, &mut pts, &b, &Point3::origin(), &params).unwrap();
        assert_eq!(plan.point_indices, vec![0, 1]);
        assert!((pts[0][0] - 8.15).abs() < 1e-5, "{:?}", pts[0]);
        assert_eq!(pts[2], before[2]);
        assert_eq!(pts[0][3], 0.5);
    }
}
