//! [`FieldIndex`]: the roots of a lattice indexed for k-nearest-neighbour queries, three ways that must agree
//! (property-tested): kiddo's kd-tree (any k, any point), the 3 x 3 x 3 block of the regular grid (k <= 8) and
//! the closed form for k <= 2 (`two` runs it a chunk of points at a time).

use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};

use super::lattice::Lattice;
use super::params::{FieldError, FieldParams};

/// Largest k answered by the regular-lattice block search (27 roots in the block).
const BLOCK_MAX_K: usize = 8;

/// The kd-tree over a lattice's roots, built once and shared by every field on that lattice (all fields of a
/// bank share one lattice).
#[derive(Debug)]
pub struct FieldIndex {
    pub(super) lattice: Lattice,
    tree: ImmutableKdTree<f32, 3>,
    /// The root coordinates along each axis (`roots[r] = [axes[0][ix], axes[1][iy], axes[2][iz]]`): the fast
    /// path looks a coordinate up as soon as it has rounded that axis, without forming the root index first.
    pub(super) axes: [Vec<f32>; 3],
    /// `1 / t` in f32.
    pub(super) inv_t: f32,
    /// `(dims - 1) / 2 + 1/2` per axis: root index plus one half of a coordinate times `1 / t`.
    pub(super) round_offset: [f32; 3],
    /// `dims - 1` per axis.
    pub(super) max_index: [i32; 3],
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
}
