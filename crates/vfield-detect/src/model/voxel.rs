//! The deterministic pillar builder: which point goes into which pillar, in point order (OpenPCDet's
//! `points_to_voxel`), as plain indices so that features can be gathered differentiably from point coordinates.

use crate::config::VoxelConfig;

/// Marks an empty slot of a pillar.
pub const EMPTY_SLOT: u32 = u32::MAX;

/// The pillar grid of a [`VoxelConfig`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PillarGrid {
    /// `[x_min, y_min, z_min, x_max, y_max, z_max]`, metres.
    pub range_m: [f32; 6],
    /// Pillar footprint `[x, y]`, metres.
    pub pillar_m: [f32; 2],
    /// Pillars along x.
    pub nx: usize,
    /// Pillars along y.
    pub ny: usize,
    /// Slots per pillar.
    pub max_points: usize,
}

/// The pillars of one frame.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Pillars {
    /// `(ix, iy)` of each pillar, in order of creation (first point's order).
    pub coords: Vec<[u32; 2]>,
    /// `coords.len() * max_points` point indices into the frame's points, [`EMPTY_SLOT`] for unused slots.
    pub slots: Vec<u32>,
    /// Points in each pillar (at most `max_points`).
    pub counts: Vec<u32>,
    /// Points of the frame inside the range (whether kept or dropped by the capacity limits).
    pub in_range: usize,
}

impl Pillars {
    /// Number of pillars.
    #[must_use]
    pub fn len(&self) -> usize {
        self.coords.len()
    }

    /// Whether there are no pillars.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.coords.is_empty()
    }

    /// Whether point `i` of the frame is used by some pillar (only those receive gradients).
    #[must_use]
    pub fn used_points(&self, n_points: usize) -> Vec<bool> {
        let mut used = vec![false; n_points];
        for &s in &self.slots {
            if let Some(u) = used.get_mut(s as usize) {
                *u = true;
            }
        }
        used
    }
}

impl PillarGrid {
    /// The grid of a voxel configuration.
    #[must_use]
    pub fn new(cfg: &VoxelConfig) -> Self {
        let (nx, ny) = cfg.grid_size();
        Self { range_m: cfg.range_m, pillar_m: cfg.pillar_m, nx, ny, max_points: cfg.max_points_per_pillar }
    }

    /// The pillar `(ix, iy)` of a point, `None` outside the range (lower bounds inclusive, upper exclusive) or for
    /// non-finite coordinates.
    #[must_use]
    pub fn cell(&self, p: [f32; 3]) -> Option<(usize, usize)> {
        let r = &self.range_m;
        if !(p[2] >= r[2] && p[2] < r[5]) {
            return None;
        }
        let fx = ((p[0] - r[0]) / self.pillar_m[0]).floor();
        let fy = ((p[1] - r[1]) / self.pillar_m[1]).floor();
        // `!(x >= 0)` also rejects NaN.
        if !(fx >= 0.0 && fy >= 0.0) {
            return None;
        }
        let (ix, iy) = (fx as usize, fy as usize);
        (ix < self.nx && iy < self.ny).then_some((ix, iy))
    }

    /// Centre of pillar `(ix, iy)` in the x-y plane.
    #[must_use]
    pub fn center(&self, ix: u32, iy: u32) -> [f32; 2] {
        [self.range_m[0] + (ix as f32 + 0.5) * self.pillar_m[0], self.range_m[1] + (iy as f32 + 0.5) * self.pillar_m[1]]
    }

    /// Groups the points of a frame into at most `max_pillars` pillars of at most `max_points` points each.
    /// Deterministic: pillars are created in the order of their first point, points fill slots in order, and
    /// points past either limit are dropped (so a seeded point shuffle decides which ones when a limit bites).
    #[must_use]
    pub fn voxelize<P: AsRef<[f32]>>(&self, points: &[P], max_pillars: usize) -> Pillars {
        let mut lookup = vec![u32::MAX; self.nx * self.ny];
        let mut out = Pillars::default();
        for (i, p) in points.iter().enumerate() {
            let p = p.as_ref();
            if p.len() < 3 {
                continue;
            }
            let Some((ix, iy)) = self.cell([p[0], p[1], p[2]]) else { continue };
            out.in_range += 1;
            let cell = iy * self.nx + ix;
            let mut pid = lookup[cell];
            if pid == u32::MAX {
                if out.coords.len() >= max_pillars {
                    continue;
                }
                pid = out.coords.len() as u32;
                lookup[cell] = pid;
                out.coords.push([ix as u32, iy as u32]);
                out.counts.push(0);
                out.slots.extend(std::iter::repeat_n(EMPTY_SLOT, self.max_points));
            }
            let k = out.counts[pid as usize] as usize;
            if k < self.max_points {
                out.slots[pid as usize * self.max_points + k] = i as u32;
                out.counts[pid as usize] += 1;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn grid() -> PillarGrid {
        PillarGrid { range_m: [0.0, -4.0, -3.0, 8.0, 4.0, 1.0], pillar_m: [1.0, 1.0], nx: 8, ny: 8, max_points: 3 }
    }

    #[test]
    fn cells_and_bounds() {
        let g = grid();
        assert_eq!(g.cell([0.0, -4.0, -3.0]), Some((0, 0)));
        assert_eq!(g.cell([7.99, 3.99, 0.99]), Some((7, 7)));
        assert_eq!(g.cell([8.0, 0.0, 0.0]), None);
        assert_eq!(g.cell([0.0, 0.0, 1.0]), None);
        assert_eq!(g.cell([-0.01, 0.0, 0.0]), None);
        assert_eq!(g.cell([f32::NAN, 0.0, 0.0]), None);
        assert_eq!(g.center(0, 0), [0.5, -3.5]);
    }

    #[test]
    fn order_and_limits() {
        let g = grid();
        let pts = [
            [0.5f32, 0.5, 0.0, 0.0], // pillar 0 at (0, 4)
            [3.5, 0.5, 0.0, 0.0],    // pillar 1
            [0.6, 0.4, 0.0, 0.0],    // pillar 0
            [0.7, 0.4, 0.0, 0.0],    // pillar 0
            [0.8, 0.4, 0.0, 0.0],    // dropped: pillar 0 full
            [20.0, 0.0, 0.0, 0.0],   // out of range
            [5.5, 0.5, 0.0, 0.0],    // dropped: max_pillars = 2
        ];
        let p = g.voxelize(&pts, 2);
        assert_eq!(p.coords, vec![[0, 4], [3, 4]]);
        assert_eq!(p.counts, vec![3, 1]);
        assert_eq!(&p.slots[..3], &[0, 2, 3]);
        assert_eq!(&p.slots[3..], &[1, EMPTY_SLOT, EMPTY_SLOT]);
        assert_eq!(p.in_range, 6);
        assert_eq!(p.used_points(7), vec![true, true, true, true, false, false, false]);
    }

    proptest! {
        #[test]
        fn deterministic_and_consistent(pts in proptest::collection::vec((-1.0f32..9.0, -5.0f32..5.0, -4.0f32..2.0), 0..300)) {
            let g = grid();
            let pts: Vec<[f32; 4]> = pts.into_iter().map(|(x, y, z)| [x, y, z, 0.0]).collect();
            let a = g.voxelize(&pts, 20);
            let b = g.voxelize(&pts, 20);
            prop_assert_eq!(&a, &b);
            prop_assert!(a.len() <= 20);
            for (pid, c) in a.coords.iter().enumerate() {
                let n = a.counts[pid] as usize;
                prop_assert!(n >= 1 && n <= g.max_points);
                for k in 0..g.max_points {
                    let s = a.slots[pid * g.max_points + k];
                    if k < n {
                        let p = pts[s as usize];
                        prop_assert_eq!(g.cell([p[0], p[1], p[2]]), Some((c[0] as usize, c[1] as usize)));
                    } else {
                        prop_assert_eq!(s, EMPTY_SLOT);
                    }
                }
            }
            // Every pillar cell is unique.
            let mut cells: Vec<_> = a.coords.clone();
            cells.sort_unstable();
            cells.dedup();
            prop_assert_eq!(cells.len(), a.len());
        }
    }
}
