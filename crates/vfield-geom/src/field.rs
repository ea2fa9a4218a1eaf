//! The 3D-VField vector field (paper Sec. 3.1-3.2): a lattice of roots over the default box `B_o`, one 3-vector
//! per root, and the ray-constrained deformation of one object's points, exposed as a reusable [`DeformPlan`].
//!
//! How a point `p` of an object with box `b` moves (sensor at `o`):
//! 1. `q = R(b.yaw)^T (p - b.center) / b.size * B_o.size` (box-normalised, so one field fits any box);
//! 2. the `k` nearest roots `j` of `q` (kiddo kd-tree over the roots, built once per lattice) with distances
//!    `d_ij` measured in the `B_o` frame (so a scaled copy of a box gets the same roots and weights);
//! 3. the root vectors, stored in the object frame, are rotated to the sensor frame by `R(b.yaw)`;
//! 4. with the ray constraint each is projected on the view ray `u_i = (p_i - o) / |p_i - o|`:
//!    `r_ij = (R v_j . u_i) u_i`;
//! 5. aggregated, `m_i = sum_j w_ij r_ij`, with weights from [`Aggregation`];
//! 6. `|m_i|_2` is clamped to `eps` (the vectors themselves are kept in `|v|_inf <= eps` by
//!    [`VectorField::project_linf`], the PGD projection).
//!
//! Points outside the box are never touched and the point count never changes.

use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Point3, Vector3};

use crate::box3::Box3;
use crate::point::{PointXyz, xyz_f64};
use crate::rng::SplitMix64;

mod two;

/// How the `k` projected neighbour vectors of a point are combined.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "kebab-case"))]
pub enum Aggregation {
    /// Only the nearest root (`k` is treated as 1).
    Nearest,
    /// `m = sum_j r_j`.
    Sum,
    /// `m = sum_j r_j / k`.
    Average,
    /// The paper's literal formula, `m = sum_j d_j r_j / k`, `d_j` in metres of the `B_o` frame. The weight grows
    /// with distance, and since the nearest root is at most `sqrt(3) t / 2 = 0.17 m` away for `t = 0.2` (the
    /// second and third at most ~0.33 m) it also shrinks the displacement to a fraction of the vector.
    DistanceLiteral,
    /// Normalised inverse-distance weights, `w_j = (1 / d_j) / sum_l (1 / d_l)`: a smooth interpolation
    /// between neighbouring roots that keeps the vectors' magnitude.
    InverseDistance,
}

impl Aggregation {
    /// All modes, for ablations.
    pub const ALL: [Self; 5] = [Self::Nearest, Self::Sum, Self::Average, Self::DistanceLiteral, Self::InverseDistance];

    /// The name used in configs and reports.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Nearest => "nearest",
            Self::Sum => "sum",
            Self::Average => "average",
            Self::DistanceLiteral => "distance-literal",
            Self::InverseDistance => "inverse-distance",
        }
    }

    /// Parses [`Self::name`]; `distance` is accepted for the inverse-distance default.
    #[must_use]
    pub fn from_name(s: &str) -> Option<Self> {
        Some(match s {
            "nearest" => Self::Nearest,
            "sum" => Self::Sum,
            "average" => Self::Average,
            "distance-literal" => Self::DistanceLiteral,
            "inverse-distance" | "distance" => Self::InverseDistance,
            _ => return None,
        })
    }
}

/// The deformation variants of the paper's Table 5 (ablation on the constraints).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "kebab-case"))]
pub enum Variant {
    /// All constraints (ray, k = 2 distance smoothing, eps), but the field is random, not learned.
    NoLearn,
    /// Learned, without ray projection and without smoothing (k = 1); eps still bounds the vectors.
    Unleash,
    /// Learned, ray projection only (k = 1, nearest root).
    Ray,
    /// Learned, ray projection and k = 2 distance smoothing: 3D-VField.
    Full,
}

impl Variant {
    /// Whether fields of this variant are optimised against the detector.
    #[must_use]
    pub fn learns(self) -> bool {
        !matches!(self, Self::NoLearn)
    }

    /// The name used in configs and reports.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::NoLearn => "no-learn",
            Self::Unleash => "unleash",
            Self::Ray => "ray",
            Self::Full => "full",
        }
    }
}

/// Everything that decides how a field is laid out and applied. Defaults are the paper's (Sec. 4 and supp.):
/// `t = 0.20 m`, `B_o = 4.6 x 1.8 x 1.6 m` (23 x 9 x 8 = 1656 roots), `eps = 0.30 m`, `k = 2`, ray constraint on.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct FieldParams {
    /// Lattice step, metres.
    pub t: f64,
    /// The default box `B_o` as `(l, w, h)`, metres.
    pub default_box: [f64; 3],
    /// Bound on the vectors (`|v|_inf <= eps`) and on each point's displacement (`|m|_2 <= eps`), metres.
    pub eps: f64,
    /// Neighbouring roots per point.
    pub k: usize,
    /// How neighbours are combined.
    pub aggregation: Aggregation,
    /// Project vectors on the view ray (sensor-aware deformation).
    pub ray_constraint: bool,
    /// Points within this margin outside the box are moved too (0 = the box itself).
    pub box_margin: f64,
}

impl Default for FieldParams {
    fn default() -> Self {
        Self {
            t: 0.20,
            default_box: [4.6, 1.8, 1.6],
            eps: 0.30,
            k: 2,
            aggregation: Aggregation::InverseDistance,
            ray_constraint: true,
            box_margin: 0.0,
        }
    }
}

impl FieldParams {
    /// The parameters of one of the paper's Table 5 variants, keeping `t`, `B_o` and `eps` of `self`.
    #[must_use]
    pub fn with_variant(mut self, v: Variant) -> Self {
        match v {
            Variant::NoLearn | Variant::Full => {
                let d = Self::default();
                self.k = d.k;
                self.aggregation = d.aggregation;
                self.ray_constraint = true;
            }
            Variant::Ray => {
                self.k = 1;
                self.aggregation = Aggregation::Nearest;
                self.ray_constraint = true;
            }
            Variant::Unleash => {
                self.k = 1;
                self.aggregation = Aggregation::Nearest;
                self.ray_constraint = false;
            }
        }
        self
    }

    /// The effective number of neighbours (1 for [`Aggregation::Nearest`]).
    #[must_use]
    pub fn effective_k(&self) -> usize {
        if self.aggregation == Aggregation::Nearest { 1 } else { self.k.max(1) }
    }
}

/// Why a field or lattice cannot be built or used.
#[derive(Debug, Clone, PartialEq)]
pub enum FieldError {
    /// `t` or a box side is not finite and positive.
    BadLattice { t: f64, default_box: [f64; 3] },
    /// The lattice would have more roots than `u32` indices allow.
    TooManyRoots(usize),
    /// A field's vector count does not match the lattice.
    LengthMismatch { vectors: usize, roots: usize },
    /// The kd-tree could not be built.
    Index(String),
}

impl std::fmt::Display for FieldError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::BadLattice { t, default_box } => {
                write!(f, "bad lattice: step t = {t} m over default box {default_box:?} m")
            }
            Self::TooManyRoots(n) => write!(f, "lattice with {n} roots is too large"),
            Self::LengthMismatch { vectors, roots } => {
                write!(f, "field has {vectors} vectors but the lattice has {roots} roots")
            }
            Self::Index(e) => write!(f, "cannot build the root index: {e}"),
        }
    }
}
impl std::error::Error for FieldError {}

/// Roots on a regular grid over `B_o`, at cell centres: `n_a = ceil(size_a / t)` roots along each axis, centred,
/// so `4.6 x 1.8 x 1.6` with `t = 0.2` gives `23 x 9 x 8 = 1656`. Root `(ix, iy, iz)` has index
/// `(ix * ny + iy) * nz + iz`; coordinates are in the `B_o` frame (origin at its centre, x along the heading).
#[derive(Debug, Clone, PartialEq)]
pub struct Lattice {
    t: f64,
    default_box: [f64; 3],
    dims: [usize; 3],
    roots: Vec<[f32; 3]>,
}

impl Lattice {
    /// Builds the lattice of `params`.
    ///
    /// # Errors
    /// [`FieldError::BadLattice`] for a non-positive step or box, [`FieldError::TooManyRoots`] past `u32`.
    pub fn new(params: &FieldParams) -> Result<Self, FieldError> {
        let (t, b) = (params.t, params.default_box);
        let ok = |x: f64| x.is_finite() && x > 0.0;
        if !ok(t) || !b.iter().all(|&s| ok(s)) {
            return Err(FieldError::BadLattice { t, default_box: b });
        }
        // A small tolerance so that 4.6 / 0.2 = 22.999999999999996 still gives 23.
        let n = |s: f64| ((s / t) - 1e-9).ceil().max(1.0);
        let dims_f = [n(b[0]), n(b[1]), n(b[2])];
        let total = dims_f[0] * dims_f[1] * dims_f[2];
        if total > f64::from(u32::MAX) {
            return Err(FieldError::TooManyRoots(total as usize));
        }
        let dims = dims_f.map(|d| d as usize);
        let coord = |i: usize, n: usize| root_coordinate(i as f32, 0.5 * (n as f32 - 1.0), t as f32);
        let mut roots = Vec::with_capacity(dims[0] * dims[1] * dims[2]);
        for ix in 0..dims[0] {
            for iy in 0..dims[1] {
                for iz in 0..dims[2] {
                    roots.push([coord(ix, dims[0]), coord(iy, dims[1]), coord(iz, dims[2])]);
                }
            }
        }
        Ok(Self { t, default_box: b, dims, roots })
    }

    /// Number of roots.
    #[must_use]
    pub fn len(&self) -> usize {
        self.roots.len()
    }

    /// Always false for a built lattice; present for API symmetry.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.roots.is_empty()
    }

    /// Roots per axis `(nx, ny, nz)`.
    #[must_use]
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }

    /// Root coordinates in the `B_o` frame.
    #[must_use]
    pub fn roots(&self) -> &[[f32; 3]] {
        &self.roots
    }

    /// The step `t`.
    #[must_use]
    pub fn step(&self) -> f64 {
        self.t
    }

    /// `B_o` as `(l, w, h)`.
    #[must_use]
    pub fn default_box(&self) -> [f64; 3] {
        self.default_box
    }
}

/// One field: a vector per root, in metres, expressed in the object frame (x along the heading, z up).
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct VectorField {
    /// `vectors[r]` belongs to root `r` of the lattice.
    pub vectors: Vec<[f32; 3]>,
}

impl VectorField {
    /// The zero field (the identity deformation).
    #[must_use]
    pub fn zeros(lattice: &Lattice) -> Self {
        Self { vectors: vec![[0.0; 3]; lattice.len()] }
    }

    /// Each component uniform in `[-amplitude, amplitude)`, seeded (the paper initialises with 1 cm).
    #[must_use]
    pub fn random_uniform(lattice: &Lattice, amplitude: f64, seed: u64) -> Self {
        let mut rng = SplitMix64::new(seed);
        let vectors = (0..lattice.len()).map(|_| [0; 3].map(|_| rng.uniform(-amplitude, amplitude) as f32)).collect();
        Self { vectors }
    }

    /// The PGD projection onto `|v|_inf <= eps`: clamps every component.
    pub fn project_linf(&mut self, eps: f64) {
        let e = eps as f32;
        for v in &mut self.vectors {
            for c in v.iter_mut() {
                *c = c.clamp(-e, e);
            }
        }
    }

    /// `max_r |v_r|_inf`.
    #[must_use]
    pub fn linf_norm(&self) -> f32 {
        self.vectors.iter().flatten().fold(0.0, |m, c| m.max(c.abs()))
    }
}

/// An object's box frame with its rotation and scale precomputed (one `sin_cos` per object, not per point).
#[derive(Debug, Clone, Copy)]
struct BoxFrame {
    center: Point3<f64>,
    cos: f64,
    sin: f64,
    /// `B_o.size / b.size` per axis (0 for a degenerate side).
    scale: [f64; 3],
}

impl BoxFrame {
    fn new(b: &Box3, default_box: [f64; 3]) -> Self {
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
    fn local(&self, p: &Point3<f64>) -> Point3<f64> {
        let d = p - self.center;
        Point3::new(self.cos * d.x + self.sin * d.y, -self.sin * d.x + self.cos * d.y, d.z)
    }

    #[inline]
    fn normalise(&self, q: &Point3<f64>) -> [f32; 3] {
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

/// Largest k answered by the regular-lattice block search (27 roots in the block).
const BLOCK_MAX_K: usize = 8;

/// The kd-tree over a lattice's roots, built once and shared by every field on that lattice (all fields of a
/// bank share one lattice).
#[derive(Debug)]
pub struct FieldIndex {
    lattice: Lattice,
    tree: ImmutableKdTree<f32, 3>,
    /// The root coordinates along each axis (`roots[r] = [axes[0][ix], axes[1][iy], axes[2][iz]]`): the fast
    /// path looks a coordinate up as soon as it has rounded that axis, without forming the root index first.
    axes: [Vec<f32>; 3],
    /// `1 / t` in f32.
    inv_t: f32,
    /// `(dims - 1) / 2 + 1/2` per axis: root index plus one half of a coordinate times `1 / t`.
    round_offset: [f32; 3],
    /// `dims - 1` per axis.
    max_index: [i32; 3],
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
    /// Bound on `|m|_2`.
    pub eps: f32,
}

impl FieldIndex {
    /// Builds the lattice of `params` and its kd-tree.
    ///
    /// # Errors
    /// See [`Lattice::new`]; [`FieldError::Index`] if kiddo refuses the roots.
    pub fn new(params: &FieldParams) -> Result<Self, FieldError> {
        let lattice = Lattice::new(params)?;
        let tree = ImmutableKdTree::<f32, 3>::new_from_slice(lattice.roots())
            .map_err(|e| FieldError::Index(format!("{e:?}")))?;
        let [nx, ny, nz] = lattice.dims;
        let axis = |n: usize, stride: usize, a: usize| (0..n).map(|i| lattice.roots[i * stride][a]).collect();
        let axes = [axis(nx, ny * nz, 0), axis(ny, nz, 1), axis(nz, 1, 2)];
        let inv_t = (1.0 / lattice.t) as f32;
        let round_offset = lattice.dims.map(|d| 0.5 * (d as f32 - 1.0) + 0.5);
        // The lattice has at most u32::MAX roots, so an axis with more than i32::MAX roots is not buildable
        // in memory; saturate anyway rather than wrap.
        let max_index = lattice.dims.map(|d| i32::try_from(d - 1).unwrap_or(i32::MAX));
        Ok(Self { lattice, tree, axes, inv_t, round_offset, max_index })
    }

    /// The lattice.
    #[must_use]
    pub fn lattice(&self) -> &Lattice {
        &self.lattice
    }

    /// The `k` nearest roots of a point `q` in the `B_o` frame with their euclidean distances, nearest first.
    ///
    /// The lattice is regular, so the 3 x 3 x 3 block of roots around the nearest one is searched first; every
    /// root outside that block is at least `1.5 t` away, so when the k-th candidate is closer than that the
    /// answer is exact. Otherwise (large k, points far outside the box) the kd-tree answers. Both give the same
    /// roots (property-tested), ties broken by root index in the fast path.
    pub fn nearest_roots(&self, q: [f32; 3], k: usize, out: &mut Vec<(u32, f32)>) {
        out.clear();
        let k = k.clamp(1, self.lattice.len());
        if k <= 2 && self.nearest_two(q, k, out) {
            return;
        }
        if k <= BLOCK_MAX_K && self.nearest_in_block(q, k, out) {
            return;
        }
        out.clear();
        self.nearest_roots_kdtree(q, k, out);
    }

    /// [`Self::nearest_roots`] answered by the kd-tree alone.
    pub fn nearest_roots_kdtree(&self, q: [f32; 3], k: usize, out: &mut Vec<(u32, f32)>) {
        out.clear();
        let k = k.clamp(1, self.lattice.len());
        let Some(k) = NonZero::new(k) else { return };
        let found = self.tree.query(&q).nearest_n::<SquaredEuclidean<f32>>(k).execute();
        out.extend(found.iter().map(|n| (n.item, n.distance.max(0.0).sqrt())));
    }

    /// Per-axis rounding of `q` to the grid, clamped: the nearest root. On a regular grid the distance is
    /// separable, so this is exact. `None` for a non-finite `q`.
    #[inline]
    fn nearest_index(&self, q: [f32; 3]) -> Option<[usize; 3]> {
        if !(q[0].is_finite() && q[1].is_finite() && q[2].is_finite()) {
            return None;
        }
        Some(self.nearest_index_finite(q))
    }

    /// [`Self::nearest_index`] for a finite `q` (a non-finite one gives some valid index, never a panic).
    #[inline]
    fn nearest_index_finite(&self, q: [f32; 3]) -> [usize; 3] {
        let mut c = [0usize; 3];
        for a in 0..3 {
            // A multiply, not a divide: the two differ only for points halfway between two roots, where either
            // root is the nearest. `as i32` truncates and saturates; after `+ 0.5` and the clamp that is
            // round-half-up without a libm call.
            let f = q[a] * self.inv_t + self.round_offset[a];
            c[a] = (f as i32).clamp(0, self.max_index[a]) as usize;
        }
        c
    }

    /// k = 1 and k = 2: the nearest root, and the second nearest among its six face neighbours. Exact: any other
    /// root can be moved one step towards the nearest along an axis where they differ without getting farther.
    /// Stepping along axis `a` towards `q` costs `t^2 - 2 t |delta_a|` in squared distance (away from it,
    /// `t^2 + 2 t |delta_a|`), so the best axis is found without a search.
    #[inline]
    fn nearest_two(&self, q: [f32; 3], k: usize, out: &mut Vec<(u32, f32)>) -> bool {
        match self.nearest_two_array(q, k) {
            Some((found, n)) => {
                out.extend_from_slice(&found[..n]);
                true
            }
            None => false,
        }
    }

    /// [`Self::nearest_two`] into a fixed array (no allocation): the roots found and how many (k).
    ///
    /// The six face neighbours are scored in ascending root order with a strict `<`, so ties go to the lower
    /// root index, and the scoring has no data-dependent branch (the side of `q` on each axis is random for
    /// real points, and a mispredicted branch per axis used to cost more than the arithmetic).
    #[inline]
    fn nearest_two_array(&self, q: [f32; 3], k: usize) -> Option<([(u32, f32); 2], usize)> {
        let c = self.nearest_index(q)?;
        self.nearest_two_at(q, c, k)
    }

    /// [`Self::nearest_two_array`] around the nearest root `c` of `q`.
    #[inline]
    fn nearest_two_at(&self, q: [f32; 3], c: [usize; 3], k: usize) -> Option<([(u32, f32); 2], usize)> {
        let l = &self.lattice;
        let dims = l.dims;
        let t = l.t as f32;
        let strides = [dims[1] * dims[2], dims[2], 1];
        let r0 = (c[0] * strides[0] + c[1] * strides[1] + c[2]) as u32;
        let ax = &self.axes;
        let delta = [q[0] - ax[0][c[0]], q[1] - ax[1][c[1]], q[2] - ax[2][c[2]]];
        let d0 = delta[0] * delta[0] + delta[1] * delta[1] + delta[2] * delta[2];
        let mut found = [(r0, d0.sqrt()), (r0, 0.0)];
        if k == 1 {
            return Some((found, 1));
        }
        // (cost, axis, step): minus sides from the largest stride down, then plus sides from the smallest up,
        // which is ascending root index.
        let (mut best_cost, mut best_axis, mut best_plus) = (f32::INFINITY, usize::MAX, false);
        for a in 0..3 {
            let cost = if c[a] > 0 { t * t + 2.0 * t * delta[a] } else { f32::INFINITY };
            if cost < best_cost {
                (best_cost, best_axis, best_plus) = (cost, a, false);
            }
        }
        for a in (0..3).rev() {
            let cost = if c[a] + 1 < dims[a] { t * t - 2.0 * t * delta[a] } else { f32::INFINITY };
            if cost < best_cost {
                (best_cost, best_axis, best_plus) = (cost, a, true);
            }
        }
        if best_axis >= 3 {
            return None; // a lattice of one root
        }
        // Recompute the distance directly (the cost form loses a few ulps): only one coordinate differs.
        let (stride, ci) = (strides[best_axis] as u32, c[best_axis]);
        let (r1, c1) = if best_plus { (r0 + stride, ci + 1) } else { (r0 - stride, ci - 1) };
        let mut delta1 = delta;
        delta1[best_axis] = q[best_axis] - ax[best_axis][c1];
        let d1 = delta1[0] * delta1[0] + delta1[1] * delta1[1] + delta1[2] * delta1[2];
        found[1] = (r1, d1.sqrt());
        Some((found, 2))
    }

    /// Top-k search in the 3 x 3 x 3 block around the nearest root; false when the block cannot prove exactness.
    fn nearest_in_block(&self, q: [f32; 3], k: usize, out: &mut Vec<(u32, f32)>) -> bool {
        let l = &self.lattice;
        let t = l.t as f32;
        let dims = l.dims;
        let Some(centre) = self.nearest_index(q) else { return false };
        let range = |a: usize| centre[a].saturating_sub(1)..=(centre[a] + 1).min(dims[a] - 1);
        // (squared distance, root index), kept sorted ascending, at most k long.
        let mut best: [(f32, u32); BLOCK_MAX_K] = [(f32::INFINITY, u32::MAX); BLOCK_MAX_K];
        let mut n = 0usize;
        for ix in range(0) {
            for iy in range(1) {
                for iz in range(2) {
                    let r = ((ix * dims[1] + iy) * dims[2] + iz) as u32;
                    let root = l.roots[r as usize];
                    let d2 = (q[0] - root[0]).powi(2) + (q[1] - root[1]).powi(2) + (q[2] - root[2]).powi(2);
                    if n == k && (d2, r) >= best[k - 1] {
                        continue;
                    }
                    let mut pos = n.min(k - 1);
                    while pos > 0 && (d2, r) < best[pos - 1] {
                        best[pos] = best[pos - 1];
                        pos -= 1;
                    }
                    best[pos] = (d2, r);
                    n = (n + 1).min(k);
                }
            }
        }
        let bound = 1.5 * t;
        if n < k || best[k - 1].0 > bound * bound {
            return false;
        }
        out.extend(best[..k].iter().map(|&(d2, r)| (r, d2.max(0.0).sqrt())));
        true
    }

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
            eps: params.eps as f32,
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
        plan.eps = params.eps as f32;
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

/// The coordinate of root `i` along an axis with `(n - 1) / 2 = half` and step `t`. One f32 expression shared by
/// [`Lattice::new`] and the fast paths, so that a coordinate recomputed from its index equals the stored root
/// bit for bit.
#[inline]
fn root_coordinate(i: f32, half: f32, t: f32) -> f32 {
    (i - half) * t
}

#[inline]
fn push_weights(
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
            // sum_j w_j v_j in the object frame, then rotate once: R is linear.
            let mut a = [0.0f32; 3];
            for (&r, &wj) in nb.iter().zip(w) {
                let vj = v[r as usize];
                a[0] += wj * vj[0];
                a[1] += wj * vj[1];
                a[2] += wj * vj[2];
            }
            let mut m = [c * a[0] - s * a[1], s * a[0] + c * a[1], a[2]];
            if self.ray_constraint {
                let dot = m[0] * u[0] + m[1] * u[1] + m[2] * u[2];
                m = [dot * u[0], dot * u[1], dot * u[2]];
            }
            // Compare squares first: most displacements are inside the bound and need no square root.
            let n2 = m[0] * m[0] + m[1] * m[1] + m[2] * m[2];
            if n2 > self.eps * self.eps && n2 > 0.0 {
                let r = self.eps / n2.sqrt();
                m = [m[0] * r, m[1] * r, m[2] * r];
            }
            f(i, m);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_lattice_has_1656_roots() {
        let l = Lattice::new(&FieldParams::default()).unwrap();
        assert_eq!(l.dims(), [23, 9, 8]);
        assert_eq!(l.len(), 1656);
        // centred, cell-centre roots
        let r0 = l.roots()[0];
        assert!((r0[0] + 2.2).abs() < 1e-6 && (r0[1] + 0.8).abs() < 1e-6 && (r0[2] + 0.7).abs() < 1e-6);
    }

    #[test]
    fn bad_lattice_is_an_error() {
        let p = FieldParams { t: 0.0, ..FieldParams::default() };
        assert!(matches!(Lattice::new(&p), Err(FieldError::BadLattice { .. })));
        let p = FieldParams { default_box: [4.0, f64::NAN, 1.0], ..FieldParams::default() };
        assert!(Lattice::new(&p).is_err());
    }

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

    #[test]
    fn variants_presets() {
        let d = FieldParams::default();
        assert_eq!(d.with_variant(Variant::Ray).effective_k(), 1);
        assert!(!d.with_variant(Variant::Unleash).ray_constraint);
        assert!(d.with_variant(Variant::Full).ray_constraint);
        assert!(!Variant::NoLearn.learns());
        for a in Aggregation::ALL {
            assert_eq!(Aggregation::from_name(a.name()), Some(a));
        }
    }
}
