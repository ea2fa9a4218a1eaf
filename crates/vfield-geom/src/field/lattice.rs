//! The roots of a field ([`Lattice`], a regular grid over the default box `B_o`) and one field over them
//! ([`VectorField`]); the root coordinate formula lives here so every fast path recomputes it bit for bit.

use super::params::{FieldError, FieldParams};
use crate::rng::SplitMix64;

/// Roots on a regular grid over `B_o`, at cell centres: `n_a = ceil(size_a / t)` roots along each axis, centred,
/// so `4.6 x 1.8 x 1.6` with `t = 0.2` gives `23 x 9 x 8 = 1656`. Root `(ix, iy, iz)` has index
/// `(ix * ny + iy) * nz + iz`; coordinates are in the `B_o` frame (origin at its centre, x along the heading).
#[derive(Debug, Clone, PartialEq)]
pub struct Lattice {
    pub(super) t: f64,
    pub(super) default_box: [f64; 3],
    pub(super) dims: [usize; 3],
    pub(super) roots: Vec<[f32; 3]>,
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

/// The coordinate of root `i` along an axis with `(n - 1) / 2 = half` and step `t`. One f32 expression shared by
/// [`Lattice::new`] and the fast paths, so that a coordinate recomputed from its index equals the stored root
/// bit for bit.
#[inline]
pub(super) fn root_coordinate(i: f32, half: f32, t: f32) -> f32 {
    (i - half) * t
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
}
