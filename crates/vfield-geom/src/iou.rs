//! Exact rotated intersection-over-union of [`Box3`]s, bird's-eye view and 3D, single pairs and M x N matrices.
//! Owns the convex clipping of two BEV rectangles, all in `f64`, so that identical boxes give 1 at any yaw.
//! Details: docs/METHOD.md, "vfield-geom's algorithms", `iou`.

use std::cmp::Ordering;

use nalgebra::DMatrix;

use crate::box3::Box3;

/// Capacity of the clipping buffers. Clipping a convex quadrilateral by four half-planes gives at most 8 vertices;
/// rounding can at worst add a few near-duplicate vertices, which carry no area, so any beyond this are dropped.
const CAP: usize = 16;

/// Relative tolerance (of the boxes' half sizes) within which a vertex counts as on a clipping edge.
const REL_TOL: f64 = 1e-12;

/// A box prepared for repeated overlap queries: everything the clip needs, computed once.
#[derive(Debug, Clone, Copy)]
struct Prepared {
    cx: f64,
    cy: f64,
    c: f64,
    s: f64,
    hl: f64,
    hw: f64,
    /// Bounding-circle radius of the footprint.
    radius: f64,
    /// AABB half extents of the footprint.
    ex: f64,
    ey: f64,
    area: f64,
    zlo: f64,
    zhi: f64,
    volume: f64,
    /// Finite, `l > 0`, `w > 0` (and a positive area after rounding).
    bev_ok: bool,
    /// `bev_ok` and `h > 0`, finite z.
    ok_3d: bool,
}

impl Prepared {
    fn new(b: &Box3) -> Self {
        let (s, c) = b.yaw.sin_cos();
        let hl = 0.5 * b.size.x;
        let hw = 0.5 * b.size.y;
        let hh = 0.5 * b.size.z;
        let area = b.size.x * b.size.y;
        let finite_bev = b.center.x.is_finite()
            && b.center.y.is_finite()
            && s.is_finite()
            && c.is_finite()
            && b.size.x.is_finite()
            && b.size.y.is_finite();
        let bev_ok = finite_bev && b.size.x > 0.0 && b.size.y > 0.0 && area > 0.0 && area.is_finite();
        let zlo = b.center.z - hh;
        let zhi = b.center.z + hh;
        let volume = area * b.size.z;
        let ok_3d = bev_ok
            && b.size.z > 0.0
            && zlo.is_finite()
            && zhi.is_finite()
            && zhi > zlo
            && volume > 0.0
            && volume.is_finite();
        Self {
            cx: b.center.x,
            cy: b.center.y,
            c,
            s,
            hl,
            hw,
            radius: hl.hypot(hw),
            ex: c.abs() * hl + s.abs() * hw,
            ey: s.abs() * hl + c.abs() * hw,
            area,
            zlo,
            zhi,
            volume,
            bev_ok,
            ok_3d,
        }
    }

    /// A total order on the clip inputs, so that `overlap(p, q)` and `overlap(q, p)` clip the same way.
    fn canonical_cmp(&self, o: &Self) -> Ordering {
        self.cx
            .total_cmp(&o.cx)
            .then(self.cy.total_cmp(&o.cy))
            .then(self.c.total_cmp(&o.c))
            .then(self.s.total_cmp(&o.s))
            .then(self.hl.total_cmp(&o.hl))
            .then(self.hw.total_cmp(&o.hw))
    }
}

/// Far pairs: the footprints cannot touch. Conservative (never rejects a pair with positive overlap).
#[inline]
fn far_apart(p: &Prepared, q: &Prepared) -> bool {
    let dx = p.cx - q.cx;
    let dy = p.cy - q.cy;
    let r = p.radius + q.radius;
    dx * dx + dy * dy > r * r * (1.0 + 1e-12) || dx.abs() > p.ex + q.ex || dy.abs() > p.ey + q.ey
}

/// One Sutherland-Hodgman step: keeps the part of `inp[..n]` where `lim - sign * v[AXIS] >= -tol`, with
/// `sign = -1` when `NEG` (the edge `v[AXIS] = -lim`) and `+1` otherwise.
#[inline(always)]
fn clip_half_plane<const AXIS: usize, const NEG: bool>(
    inp: &[[f64; 2]; CAP],
    n: usize,
    out: &mut [[f64; 2]; CAP],
    lim: f64,
    tol: f64,
) -> usize {
    let sign = if NEG { -1.0 } else { 1.0 };
    if n == 0 {
        return 0;
    }
    let mut m = 0;
    let mut prev = inp[n - 1];
    let mut d_prev = lim - sign * prev[AXIS];
    for &cur in &inp[..n] {
        let d_cur = lim - sign * cur[AXIS];
        let cur_in = d_cur >= -tol;
        let prev_in = d_prev >= -tol;
        if cur_in != prev_in {
            // Exactly one of the two is beyond the tolerance band, so the denominator is far from zero
            // (|d_prev - d_cur| > 0); clamping t absorbs a vertex inside the band on the other side.
            let t = (d_prev / (d_prev - d_cur)).clamp(0.0, 1.0);
            let mut x = [prev[0] + t * (cur[0] - prev[0]), prev[1] + t * (cur[1] - prev[1])];
            x[AXIS] = sign * lim;
            if m < CAP {
                out[m] = x;
                m += 1;
            }
        }
        if cur_in && m < CAP {
            out[m] = cur;
            m += 1;
        }
        prev = cur;
        d_prev = d_cur;
    }
    m
}

/// Area of the intersection of the footprints of `p` and `q`, with `p` clipped in `q`'s frame.
#[inline]
fn clip_area(p: &Prepared, q: &Prepared) -> f64 {
    // p's centre and axes in q's local frame.
    let dx = p.cx - q.cx;
    let dy = p.cy - q.cy;
    let ux = q.c * dx + q.s * dy;
    let uy = -q.s * dx + q.c * dy;
    let cr = p.c * q.c + p.s * q.s;
    let sr = p.s * q.c - p.c * q.s;
    let (ax, ay) = (cr * p.hl, sr * p.hl);
    let (bx, by) = (-sr * p.hw, cr * p.hw);
    let mut buf_a = [[0.0f64; 2]; CAP];
    let mut buf_b = [[0.0f64; 2]; CAP];
    // Counter-clockwise, as Box3::bev_corners: front-left, rear-left, rear-right, front-right.
    buf_a[0] = [ux + ax + bx, uy + ay + by];
    buf_a[1] = [ux - ax + bx, uy - ay + by];
    buf_a[2] = [ux - ax - bx, uy - ay - by];
    buf_a[3] = [ux + ax - bx, uy + ay - by];
    let tol = REL_TOL * (p.hl + p.hw + q.hl + q.hw);

    // Fast path: p lies inside q (identical boxes land here, giving exactly p's area).
    let (lx, ly) = (q.hl + tol, q.hw + tol);
    if buf_a[..4].iter().all(|v| v[0].abs() <= lx && v[1].abs() <= ly) {
        return p.area;
    }

    let mut n = 4;
    n = clip_half_plane::<0, false>(&buf_a, n, &mut buf_b, q.hl, tol);
    n = clip_half_plane::<0, true>(&buf_b, n, &mut buf_a, q.hl, tol);
    n = clip_half_plane::<1, false>(&buf_a, n, &mut buf_b, q.hw, tol);
    n = clip_half_plane::<1, true>(&buf_b, n, &mut buf_a, q.hw, tol);
    if n < 3 {
        return 0.0;
    }
    let mut twice = 0.0;
    let mut prev = buf_a[n - 1];
    for &cur in &buf_a[..n] {
        twice += prev[0] * cur[1] - cur[0] * prev[1];
        prev = cur;
    }
    (0.5 * twice).clamp(0.0, p.area.min(q.area))
}

/// Overlap of two prepared footprints (0 for invalid boxes), symmetric bitwise.
#[inline]
fn overlap(p: &Prepared, q: &Prepared) -> f64 {
    if !(p.bev_ok && q.bev_ok) || far_apart(p, q) {
        return 0.0;
    }
    if p.canonical_cmp(q) == Ordering::Greater { clip_area(q, p) } else { clip_area(p, q) }
}

#[inline]
fn iou_bev_prepared(p: &Prepared, q: &Prepared) -> f64 {
    let inter = overlap(p, q);
    if inter <= 0.0 {
        return 0.0;
    }
    let union = p.area + q.area - inter;
    if union > 0.0 { (inter / union).clamp(0.0, 1.0) } else { 0.0 }
}

#[inline]
fn iou_3d_prepared(p: &Prepared, q: &Prepared) -> f64 {
    if !(p.ok_3d && q.ok_3d) {
        return 0.0;
    }
    let dz = p.zhi.min(q.zhi) - p.zlo.max(q.zlo);
    if dz <= 0.0 {
        return 0.0;
    }
    let area = overlap(p, q);
    if area <= 0.0 {
        return 0.0;
    }
    let inter = area * dz;
    let union = p.volume + q.volume - inter;
    if union > 0.0 { (inter / union).clamp(0.0, 1.0) } else { 0.0 }
}

/// Exact area (m^2) of the intersection of the bird's-eye-view footprints of `a` and `b`.
///
/// 0 when either box has a non-positive or non-finite length or width, or a non-finite centre or yaw.
#[must_use]
pub fn bev_overlap_area(a: &Box3, b: &Box3) -> f64 {
    overlap(&Prepared::new(a), &Prepared::new(b))
}

/// Bird's-eye-view IoU of two boxes, in `[0, 1]`; 0 for degenerate boxes.
#[must_use]
pub fn iou_bev(a: &Box3, b: &Box3) -> f64 {
    iou_bev_prepared(&Prepared::new(a), &Prepared::new(b))
}

/// 3D IoU of two upright boxes: BEV overlap area x z overlap / union volume, in `[0, 1]`; 0 for degenerate
/// boxes (including zero height).
#[must_use]
pub fn iou_3d(a: &Box3, b: &Box3) -> f64 {
    iou_3d_prepared(&Prepared::new(a), &Prepared::new(b))
}

/// Fills an `a.len() x b.len()` matrix with `f(a[i], b[j])`.
fn pair_matrix(a: &[Box3], b: &[Box3], f: fn(&Prepared, &Prepared) -> f64) -> DMatrix<f64> {
    let (m, n) = (a.len(), b.len());
    let mut out = DMatrix::<f64>::zeros(m, n);
    if m == 0 || n == 0 {
        return out;
    }
    let pa: Vec<Prepared> = a.iter().map(Prepared::new).collect();
    let pb: Vec<Prepared> = b.iter().map(Prepared::new).collect();
    // Column-major storage: column j holds f(a[.], b[j]) contiguously.
    let fill_column = |(col, q): (&mut [f64], &Prepared)| {
        for (v, p) in col.iter_mut().zip(&pa) {
            *v = f(p, q);
        }
    };
    #[cfg(feature = "rayon")]
    {
        // Below this many pairs the work is a few microseconds; threads would only add latency.
        const PARALLEL_MIN_PAIRS: usize = 16_384;
        if m * n >= PARALLEL_MIN_PAIRS {
            use rayon::prelude::*;
            out.as_mut_slice().par_chunks_mut(m).zip(pb.par_iter()).for_each(fill_column);
            return out;
        }
    }
    out.as_mut_slice().chunks_mut(m).zip(pb.iter()).for_each(fill_column);
    out
}

/// BEV IoU of every pair: entry `(i, j)` is `iou_bev(&a[i], &b[j])` (bitwise), shape `a.len() x b.len()`.
#[must_use]
pub fn iou_bev_matrix(a: &[Box3], b: &[Box3]) -> DMatrix<f64> {
    pair_matrix(a, b, iou_bev_prepared)
}

/// 3D IoU of every pair: entry `(i, j)` is `iou_3d(&a[i], &b[j])` (bitwise), shape `a.len() x b.len()`.
#[must_use]
pub fn iou_3d_matrix(a: &[Box3], b: &[Box3]) -> DMatrix<f64> {
    pair_matrix(a, b, iou_3d_prepared)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

    #[track_caller]
    fn check_bev(a: [f64; 7], b: [f64; 7], expected_iou: f64) {
        let (a, b) = (Box3::from_array(a), Box3::from_array(b));
        let got = iou_bev(&a, &b);
        assert!((got - expected_iou).abs() <= 1e-12, "iou_bev = {got}, expected {expected_iou}");
        assert_eq!(got.to_bits(), iou_bev(&b, &a).to_bits(), "not symmetric");
    }

    #[test]
    fn known_values() {
        // Axis-aligned, half overlapping along x: inter 1 x 1 = 1, union 2 + 2 - 1 = 3.
        check_bev([0.0, 0.0, 0.0, 2.0, 1.0, 1.0, 0.0], [1.0, 0.0, 0.0, 2.0, 1.0, 1.0, 0.0], 1.0 / 3.0);
        // A square and the same square rotated by 45 degrees: the octagon has area 2 (sqrt 2 - 1) * 4 ... for
        // a unit square the intersection is 2 * (sqrt(2) - 1), union 2 - that.
        let oct = 2.0 * (2f64.sqrt() - 1.0);
        check_bev([0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0, 1.0, 1.0, FRAC_PI_4], oct / (2.0 - oct));
        // Cross: 4 x 1 and 1 x 4 -> inter 1, union 7.
        check_bev([0.0, 0.0, 0.0, 4.0, 1.0, 1.0, 0.0], [0.0, 0.0, 0.0, 4.0, 1.0, 1.0, FRAC_PI_2], 1.0 / 7.0);
        // Touching edges only.
        check_bev([0.0, 0.0, 0.0, 2.0, 2.0, 1.0, 0.0], [2.0, 0.0, 0.0, 2.0, 2.0, 1.0, 0.0], 0.0);
        // Disjoint.
        check_bev([0.0, 0.0, 0.0, 2.0, 2.0, 1.0, 0.3], [20.0, 0.0, 0.0, 2.0, 2.0, 1.0, 0.0], 0.0);
        // Contained.
        check_bev([0.0, 0.0, 0.0, 4.0, 2.0, 1.0, 0.7], [0.1, 0.1, 0.0, 1.0, 0.5, 1.0, 0.9], 0.5 / 8.0);
    }

    #[test]
    fn identical_boxes_at_many_yaws() {
        for i in 0..720 {
            let yaw = -2.0 * PI + f64::from(i) * 0.01745329;
            let b = Box3::new([12.3, -4.5, -0.9], [3.9, 1.6, 1.56], yaw);
            assert_eq!(iou_bev(&b, &b), 1.0, "yaw {yaw}");
            assert_eq!(iou_3d(&b, &b), 1.0, "yaw {yaw}");
            // The same rectangle written with yaw + pi.
            let flipped = Box3 { yaw: yaw + PI, ..b };
            assert!((iou_bev(&b, &flipped) - 1.0).abs() <= 1e-12, "yaw {yaw}");
            assert!((iou_3d(&b, &flipped) - 1.0).abs() <= 1e-12, "yaw {yaw}");
        }
    }

    #[test]
    fn degenerate_boxes_give_zero() {
        let good = Box3::new([0.0, 0.0, 0.0], [4.0, 2.0, 1.5], 0.2);
        let bad = [
            Box3::new([0.0, 0.0, 0.0], [0.0, 2.0, 1.5], 0.2),
            Box3::new([0.0, 0.0, 0.0], [4.0, -2.0, 1.5], 0.2),
            Box3::new([f64::NAN, 0.0, 0.0], [4.0, 2.0, 1.5], 0.2),
            Box3::new([0.0, 0.0, 0.0], [f64::INFINITY, 2.0, 1.5], 0.2),
            Box3::new([0.0, 0.0, 0.0], [4.0, 2.0, 1.5], f64::NAN),
            Box3::new([0.0, 0.0, 0.0], [4.0, 2.0, 1.5], f64::INFINITY),
            Box3::new([0.0, 0.0, 0.0], [1e-200, 1e-200, 1.5], 0.0),
        ];
        for b in bad {
            for (x, y) in [(good, b), (b, good), (b, b)] {
                assert_eq!(iou_bev(&x, &y), 0.0, "{b:?}");
                assert_eq!(iou_3d(&x, &y), 0.0, "{b:?}");
                assert_eq!(bev_overlap_area(&x, &y), 0.0, "{b:?}");
            }
        }
        // Zero height: BEV fine, 3D zero.
        let flat = Box3::new([0.0, 0.0, 0.0], [4.0, 2.0, 0.0], 0.2);
        assert_eq!(iou_bev(&flat, &good), 1.0);
        assert_eq!(iou_3d(&flat, &good), 0.0);
        assert_eq!(iou_3d(&flat, &flat), 0.0);
    }

    #[test]
    fn three_d_uses_z_overlap() {
        let a = Box3::new([0.0, 0.0, 0.0], [2.0, 2.0, 2.0], 0.4);
        let b = Box3::new([0.0, 0.0, 1.0], [2.0, 2.0, 2.0], 0.4);
        // inter 4 * 1 = 4, union 8 + 8 - 4 = 12
        assert!((iou_3d(&a, &b) - 1.0 / 3.0).abs() < 1e-12);
        let c = Box3::new([0.0, 0.0, 2.0], [2.0, 2.0, 2.0], 0.4);
        assert_eq!(iou_3d(&a, &c), 0.0);
    }

    #[test]
    fn matrices_match_pairs_and_transpose() {
        let a: Vec<Box3> = (0..7)
            .map(|i| Box3::new([f64::from(i) * 0.7, 0.2 * f64::from(i), 0.0], [3.9, 1.6, 1.5], 0.3 * f64::from(i)))
            .collect();
        let b: Vec<Box3> = (0..5)
            .map(|i| Box3::new([f64::from(i) * 1.1, -0.1 * f64::from(i), 0.2], [4.2, 1.7, 1.4], -0.5 * f64::from(i)))
            .collect();
        let mb = iou_bev_matrix(&a, &b);
        let m3 = iou_3d_matrix(&a, &b);
        assert_eq!(mb.shape(), (7, 5));
        for (i, x) in a.iter().enumerate() {
            for (j, y) in b.iter().enumerate() {
                assert_eq!(mb[(i, j)].to_bits(), iou_bev(x, y).to_bits());
                assert_eq!(m3[(i, j)].to_bits(), iou_3d(x, y).to_bits());
            }
        }
        assert_eq!(iou_bev_matrix(&b, &a), mb.transpose());
        assert_eq!(iou_3d_matrix(&b, &a), m3.transpose());
        assert_eq!(iou_bev_matrix(&[], &b).shape(), (0, 5));
        assert_eq!(iou_3d_matrix(&a, &[]).shape(), (7, 0));
    }

    #[test]
    fn large_matrix_matches_pairs() {
        // Above the size where the `rayon` feature fills columns in parallel.
        let mut rng = crate::rng::SplitMix64::new(11);
        let mut gen_box = || {
            Box3::new(
                [rng.uniform(-10.0, 10.0), rng.uniform(-10.0, 10.0), rng.uniform(-0.5, 0.5)],
                [rng.uniform(1.0, 5.0), rng.uniform(1.0, 2.5), rng.uniform(1.0, 2.0)],
                rng.uniform(-PI, PI),
            )
        };
        let a: Vec<Box3> = (0..150).map(|_| gen_box()).collect();
        let b: Vec<Box3> = (0..120).map(|_| gen_box()).collect();
        let mb = iou_bev_matrix(&a, &b);
        let m3 = iou_3d_matrix(&a, &b);
        let mut nonzero = 0;
        for (i, x) in a.iter().enumerate() {
            for (j, y) in b.iter().enumerate() {
                assert_eq!(mb[(i, j)].to_bits(), iou_bev(x, y).to_bits());
                assert_eq!(m3[(i, j)].to_bits(), iou_3d(x, y).to_bits());
                nonzero += usize::from(mb[(i, j)] > 0.0);
            }
        }
        assert!(nonzero > 100, "{nonzero}");
    }
}
