//! The k <= 2 plan on the regular lattice, a chunk of points at a time (the augmentation's hot path): branch-free
//! steps over a structure of arrays that compile to SIMD, giving the same plan as [`FieldIndex::plan_into`].
//! Details: docs/METHOD.md, "vfield-geom's algorithms", `field::two`.

// Lane loops index several arrays with one lane number; iterator zips over five arrays would hide that.
#![allow(clippy::needless_range_loop)]

use nalgebra::Point3;

use super::{Aggregation, BoxFrame, DeformPlan, FieldIndex};

/// Points per chunk: four SSE or two AVX registers per coordinate.
const LANES: usize = 16;

/// Box-local and sensor-frame inputs of up to [`LANES`] points.
struct Chunk {
    /// Normalised box-local coordinates (the `B_o` frame).
    q: [[f32; LANES]; 3],
    /// Offset from the sensor origin.
    d: [[f32; LANES]; 3],
    n: usize,
}

impl Chunk {
    fn new() -> Self {
        // Unused lanes compute on q = 0, d = (1, 0, 0): finite, never written out.
        let mut d = [[0.0; LANES]; 3];
        d[0] = [1.0; LANES];
        Self { q: [[0.0; LANES]; 3], d, n: 0 }
    }
}

/// Outputs of one chunk.
struct Solved {
    r0: [u32; LANES],
    r1: [u32; LANES],
    w0: [f32; LANES],
    w1: [f32; LANES],
    ray: [[f32; LANES]; 3],
}

impl FieldIndex {
    /// Fills the plan buffers for `k` of 1 or 2 (the caller has cleared them and checked the lattice has at
    /// least `k` roots). Points whose normalised coordinates are not finite (a degenerate box) take the general
    /// path one by one.
    pub(super) fn plan_two_into(
        &self,
        points: impl Iterator<Item = (u32, Point3<f64>, Point3<f64>)>,
        frame: &BoxFrame,
        origin: &Point3<f64>,
        aggregation: Aggregation,
        k: usize,
        plan: &mut DeformPlan,
    ) {
        let mut chunk = Chunk::new();
        for (i, p, local) in points {
            let q = frame.normalise(&local);
            let d = p - origin;
            let d = [d.x as f32, d.y as f32, d.z as f32];
            if !(q.iter().all(|x| x.is_finite()) && d.iter().all(|x| x.is_finite())) {
                self.flush(&mut chunk, aggregation, k, plan);
                self.plan_one_general(i, q, d, aggregation, k, plan);
                continue;
            }
            plan.point_indices.push(i);
            let j = chunk.n;
            for a in 0..3 {
                chunk.q[a][j] = q[a];
                chunk.d[a][j] = d[a];
            }
            chunk.n += 1;
            if chunk.n == LANES {
                self.flush(&mut chunk, aggregation, k, plan);
            }
        }
        self.flush(&mut chunk, aggregation, k, plan);
    }

    /// One point through the general search (kd-tree fallback included).
    fn plan_one_general(
        &self,
        i: u32,
        q: [f32; 3],
        d: [f32; 3],
        aggregation: Aggregation,
        k: usize,
        plan: &mut DeformPlan,
    ) {
        plan.point_indices.push(i);
        plan.rays.push(unit(d));
        let mut found = Vec::with_capacity(k);
        self.nearest_roots(q, k, &mut found);
        super::push_weights(aggregation, k, &found, &mut plan.neighbours, &mut plan.weights);
    }

    /// Solves the chunk's points and appends them to the plan.
    fn flush(&self, chunk: &mut Chunk, aggregation: Aggregation, k: usize, plan: &mut DeformPlan) {
        let n = chunk.n;
        if n == 0 {
            return;
        }
        let s = self.solve(chunk, aggregation, k);
        for j in 0..n {
            plan.rays.push([s.ray[0][j], s.ray[1][j], s.ray[2][j]]);
            plan.neighbours.push(s.r0[j]);
            plan.weights.push(s.w0[j]);
            if k == 2 {
                plan.neighbours.push(s.r1[j]);
                plan.weights.push(s.w1[j]);
            }
        }
        *chunk = Chunk::new();
    }

    /// The branch-free part: rays, the nearest root, the best face neighbour, the weights.
    #[inline(never)]
    fn solve(&self, c: &Chunk, aggregation: Aggregation, k: usize) -> Solved {
        let dims = self.lattice.dims;
        let t = self.lattice.t as f32;
        let strides = [(dims[1] * dims[2]) as u32, dims[2] as u32, 1u32];
        let half = self.lattice.dims.map(|d| 0.5 * (d as f32 - 1.0));
        let mut out =
            Solved { r0: [0; LANES], r1: [0; LANES], w0: [1.0; LANES], w1: [0.0; LANES], ray: [[0.0; LANES]; 3] };

        // Unit rays (zero for a point at the sensor).
        for j in 0..LANES {
            let [x, y, z] = [c.d[0][j], c.d[1][j], c.d[2][j]];
            let len2 = x * x + y * y + z * z;
            let r = if len2 > 1e-18 { 1.0 / len2.sqrt() } else { 0.0 };
            out.ray[0][j] = x * r;
            out.ray[1][j] = y * r;
            out.ray[2][j] = z * r;
        }

        // Nearest root per axis: the rounding of `nearest_index_finite` and the coordinates of `Lattice::new`.
        let mut ci = [[0i32; LANES]; 3];
        let mut delta = [[0.0f32; LANES]; 3];
        for a in 0..3 {
            for j in 0..LANES {
                let f = c.q[a][j] * self.inv_t + self.round_offset[a];
                let i = (f as i32).clamp(0, self.max_index[a]);
                ci[a][j] = i;
                delta[a][j] = c.q[a][j] - super::root_coordinate(i as f32, half[a], t);
            }
        }
        let mut d0 = [0.0f32; LANES];
        for j in 0..LANES {
            out.r0[j] = ci[0][j] as u32 * strides[0] + ci[1][j] as u32 * strides[1] + ci[2][j] as u32;
            d0[j] = delta[0][j] * delta[0][j] + delta[1][j] * delta[1][j] + delta[2][j] * delta[2][j];
        }
        if k == 1 {
            if aggregation == Aggregation::DistanceLiteral {
                for j in 0..LANES {
                    out.w0[j] = d0[j].sqrt();
                }
            }
            return out;
        }

        // The best of the six face neighbours, scored in ascending root order (strict `<`: ties go to the lower
        // index): minus sides from the largest stride down, then plus sides from the smallest up. Stepping along
        // axis a changes the squared distance by t^2 + 2 t delta_a (minus) or t^2 - 2 t delta_a (plus).
        let mut best = [f32::INFINITY; LANES];
        let mut axis = [0u32; LANES];
        let mut plus = [false; LANES];
        for a in 0..3 {
            for j in 0..LANES {
                let cost = if ci[a][j] > 0 { t * t + 2.0 * t * delta[a][j] } else { f32::INFINITY };
                let better = cost < best[j];
                best[j] = if better { cost } else { best[j] };
                axis[j] = if better { a as u32 } else { axis[j] };
                plus[j] = plus[j] && !better;
            }
        }
        for a in (0..3).rev() {
            for j in 0..LANES {
                let cost = if ci[a][j] < self.max_index[a] { t * t - 2.0 * t * delta[a][j] } else { f32::INFINITY };
                let better = cost < best[j];
                best[j] = if better { cost } else { best[j] };
                axis[j] = if better { a as u32 } else { axis[j] };
                plus[j] = plus[j] || better;
            }
        }
        // The distance to the chosen neighbour, computed directly (the cost form loses a few ulps).
        let mut d1 = [0.0f32; LANES];
        for j in 0..LANES {
            let mut sum = 0.0f32;
            let mut offset = 0u32;
            for a in 0..3 {
                let on = axis[j] == a as u32;
                let step = if plus[j] { 1 } else { -1 };
                let i1 = ci[a][j] + if on { step } else { 0 };
                let da = c.q[a][j] - super::root_coordinate(i1 as f32, half[a], t);
                sum += da * da;
                offset = if on { strides[a] } else { offset };
            }
            d1[j] = sum;
            out.r1[j] = if plus[j] { out.r0[j].wrapping_add(offset) } else { out.r0[j].wrapping_sub(offset) };
        }
        match aggregation {
            Aggregation::Nearest | Aggregation::Sum => out.w1 = [1.0; LANES],
            Aggregation::Average => {
                out.w0 = [0.5; LANES];
                out.w1 = [0.5; LANES];
            }
            Aggregation::DistanceLiteral => {
                for j in 0..LANES {
                    out.w0[j] = d0[j].sqrt() / 2.0;
                    out.w1[j] = d1[j].sqrt() / 2.0;
                }
            }
            Aggregation::InverseDistance => {
                // (1/d0) / (1/d0 + 1/d1) = d1 / (d0 + d1): one division instead of three.
                for j in 0..LANES {
                    let (a, b) = (d0[j].sqrt().max(1e-6), d1[j].sqrt().max(1e-6));
                    let r = 1.0 / (a + b);
                    out.w0[j] = b * r;
                    out.w1[j] = a * r;
                }
            }
        }
        out
    }
}

/// The unit vector along `d`, zero for a (near) zero or non-finite `d`.
pub(super) fn unit(d: [f32; 3]) -> [f32; 3] {
    let len2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
    if len2 > 1e-18 && len2.is_finite() {
        let r = 1.0 / len2.sqrt();
        [d[0] * r, d[1] * r, d[2] * r]
    } else {
        [0.0; 3]
    }
}
