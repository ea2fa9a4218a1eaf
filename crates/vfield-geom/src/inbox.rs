//! Points in boxes for a whole frame: which points of a cloud lie in which [`Box3`], without testing every point
//! against every box. Owns the BEV grid over the boxes; the per-point test is exactly [`Box3::contains`].
//! Details: docs/METHOD.md, "vfield-geom's algorithms", `inbox`.

use crate::box3::Box3;
use crate::point::PointXyz;

/// Most cells the grid may have (bounds memory and build time whatever the boxes look like).
const MAX_CELLS: usize = 1 << 16;

/// A box prepared for the exact test: the very values [`Box3::contains`] computes.
#[derive(Debug, Clone, Copy)]
struct Prepared {
    cx: f64,
    cy: f64,
    cz: f64,
    s: f64,
    c: f64,
    /// `0.5 * size + margin`, per local axis.
    lx: f64,
    ly: f64,
    lz: f64,
}

impl Prepared {
    fn new(b: &Box3, margin: f64) -> Self {
        let (s, c) = b.yaw.sin_cos();
        Self {
            cx: b.center.x,
            cy: b.center.y,
            cz: b.center.z,
            s,
            c,
            lx: 0.5 * b.size.x + margin,
            ly: 0.5 * b.size.y + margin,
            lz: 0.5 * b.size.z + margin,
        }
    }

    /// Same arithmetic, in the same order, as `Box3::local_from_velo` followed by `Box3::contains`.
    #[inline(always)]
    fn contains(&self, x: f64, y: f64, z: f64) -> bool {
        let dx = x - self.cx;
        let dy = y - self.cy;
        let dz = z - self.cz;
        let qx = self.c * dx + self.s * dy;
        let qy = -self.s * dx + self.c * dy;
        qx.abs() <= self.lx && qy.abs() <= self.ly && dz.abs() <= self.lz
    }

    /// `true` when no point at all can pass [`Self::contains`] (a negative or NaN limit).
    fn is_empty(&self) -> bool {
        !(self.lx >= 0.0 && self.ly >= 0.0 && self.lz >= 0.0)
    }

    /// A conservative BEV bounding box `[x0, x1, y0, y1]` of the points the exact test accepts, or `None` when
    /// it is not finite.
    fn footprint(&self) -> Option<[f64; 4]> {
        let ex = self.c.abs() * self.lx + self.s.abs() * self.ly;
        let ey = self.s.abs() * self.lx + self.c.abs() * self.ly;
        // The exact test rounds `x - cx` and the rotation; a slack many orders above that rounding keeps the
        // footprint conservative.
        let slack = 1e-9 * (1.0 + self.cx.abs() + self.cy.abs() + ex + ey);
        let f = [self.cx - ex - slack, self.cx + ex + slack, self.cy - ey - slack, self.cy + ey + slack];
        f.iter().all(|v| v.is_finite()).then_some(f)
    }
}

/// The boxes binned into a BEV grid (CSR lists of box indices per cell, ascending), plus the boxes that must be
/// tested everywhere.
#[derive(Debug)]
struct Binned {
    boxes: Vec<Prepared>,
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
    inv_cell: f64,
    nx: usize,
    ny: usize,
    /// `cell_start[c]..cell_start[c + 1]` indexes `cell_boxes` for cell `c = iy * nx + ix`.
    cell_start: Vec<usize>,
    cell_boxes: Vec<u32>,
    /// Whether cell `c` holds any box.
    occupied: Vec<bool>,
    /// Boxes without a finite footprint, ascending.
    everywhere: Vec<u32>,
}

impl Binned {
    fn new(boxes: &[Box3], margin: f64) -> Self {
        let prepared: Vec<Prepared> = boxes.iter().map(|b| Prepared::new(b, margin)).collect();
        let mut everywhere = Vec::new();
        let mut binned: Vec<(u32, [f64; 4])> = Vec::new();
        for (j, p) in (0..=u32::MAX).zip(&prepared) {
            if p.is_empty() {
                continue;
            }
            match p.footprint() {
                Some(f) => binned.push((j, f)),
                None => everywhere.push(j),
            }
        }
        let mut grid = Self {
            boxes: prepared,
            x0: 0.0,
            x1: -1.0,
            y0: 0.0,
            y1: -1.0,
            inv_cell: 1.0,
            nx: 1,
            ny: 1,
            cell_start: vec![0, 0],
            cell_boxes: Vec::new(),
            occupied: vec![false],
            everywhere,
        };
        if binned.is_empty() {
            return grid;
        }
        let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        let mut mean_extent = 0.0;
        for (_, f) in &binned {
            x0 = x0.min(f[0]);
            x1 = x1.max(f[1]);
            y0 = y0.min(f[2]);
            y1 = y1.max(f[3]);
            mean_extent += (f[1] - f[0]).max(f[3] - f[2]);
        }
        mean_extent /= binned.len() as f64;
        let (w, h) = (x1 - x0, y1 - y0);
        // Cells about half a typical box wide keep the candidate lists at one or two boxes; never more than
        // MAX_CELLS cells.
        let mut cell = (0.5 * mean_extent).max((w * h / MAX_CELLS as f64).sqrt());
        if !(cell.is_finite() && cell > 0.0) {
            cell = (w.max(h)).max(1.0);
        }
        let inv_cell = 1.0 / cell;
        let nx = ((w * inv_cell) as usize).saturating_add(1).clamp(1, MAX_CELLS);
        let ny = ((h * inv_cell) as usize).saturating_add(1).clamp(1, MAX_CELLS / nx);
        grid.x0 = x0;
        grid.x1 = x1;
        grid.y0 = y0;
        grid.y1 = y1;
        grid.inv_cell = inv_cell;
        grid.nx = nx;
        grid.ny = ny;

        // Counting pass, then fill: box indices land in each cell in ascending order.
        let ranges: Vec<(u32, [usize; 4])> = binned
            .iter()
            .map(|&(j, f)| (j, [grid.cell_x(f[0]), grid.cell_x(f[1]), grid.cell_y(f[2]), grid.cell_y(f[3])]))
            .collect();
        let mut counts = vec![0usize; nx * ny + 1];
        for (_, [ix0, ix1, iy0, iy1]) in &ranges {
            for iy in *iy0..=*iy1 {
                for ix in *ix0..=*ix1 {
                    counts[iy * nx + ix + 1] += 1;
                }
            }
        }
        for c in 1..counts.len() {
            counts[c] += counts[c - 1];
        }
        let total = counts[nx * ny];
        let mut cursor = counts.clone();
        let mut cell_boxes = vec![0u32; total];
        for (j, [ix0, ix1, iy0, iy1]) in &ranges {
            for iy in *iy0..=*iy1 {
                for ix in *ix0..=*ix1 {
                    let slot = &mut cursor[iy * nx + ix];
                    cell_boxes[*slot] = *j;
                    *slot += 1;
                }
            }
        }
        grid.occupied = counts.windows(2).map(|w| w[1] > w[0]).collect();
        grid.cell_start = counts;
        grid.cell_boxes = cell_boxes;
        grid
    }

    /// Cell column of an x inside `[x0, x1]`; monotone in x, so a footprint's cells cover all its points.
    #[inline(always)]
    fn cell_x(&self, x: f64) -> usize {
        (((x - self.x0) * self.inv_cell) as usize).min(self.nx - 1)
    }

    #[inline(always)]
    fn cell_y(&self, y: f64) -> usize {
        (((y - self.y0) * self.inv_cell) as usize).min(self.ny - 1)
    }

    /// The cell of a point, or `None` outside the grid (and for NaN).
    #[inline(always)]
    fn cell_of(&self, x: f64, y: f64) -> Option<usize> {
        (x >= self.x0 && x <= self.x1 && y >= self.y0 && y <= self.y1)
            .then(|| self.cell_y(y) * self.nx + self.cell_x(x))
    }

    /// Boxes (ascending) binned in cell `c`.
    #[inline(always)]
    fn cell_list(&self, c: usize) -> &[u32] {
        match (self.cell_start.get(c), self.cell_start.get(c + 1)) {
            (Some(&lo), Some(&hi)) => self.cell_boxes.get(lo..hi).unwrap_or(&[]),
            _ => &[],
        }
    }

    /// Calls `hit(i, j)` for every point `i` and box `j` with `boxes[j]` containing `points[i]`, in ascending `i`
    /// (and, for one `i`, binned boxes ascending, then the boxes tested everywhere ascending).
    fn scan<P: PointXyz>(&self, points: &[P], mut hit: impl FnMut(usize, u32)) {
        let test = |j: u32, x: f64, y: f64, z: f64| self.boxes.get(j as usize).is_some_and(|b| b.contains(x, y, z));
        if !self.everywhere.is_empty() {
            // Rare (non-finite boxes): every point needs the slow boxes anyway.
            for (i, p) in points.iter().enumerate() {
                let [x, y, z] = p.xyz().map(f64::from);
                let binned = self.cell_of(x, y).map_or(&[][..], |c| self.cell_list(c));
                for &j in binned.iter().chain(&self.everywhere) {
                    if test(j, x, y, z) {
                        hit(i, j);
                    }
                }
            }
            return;
        }
        if self.cell_boxes.is_empty() {
            return;
        }
        // Two passes per chunk: a branch-free pass writes out the points whose cell holds a box (most points of
        // a frame are far from every object, and in random order a per-point branch would mispredict often),
        // then the exact tests run on those only.
        const CHUNK: usize = 1024;
        let mut picked = [0u16; CHUNK];
        let mut picked_cell = [0u32; CHUNK];
        let last_cell = self.nx * self.ny - 1;
        for (chunk_no, chunk) in points.chunks(CHUNK).enumerate() {
            let mut k = 0usize;
            for (t, p) in chunk.iter().enumerate() {
                let [x, y, _] = p.xyz();
                let (x, y) = (f64::from(x), f64::from(y));
                let inside = (x >= self.x0) & (x <= self.x1) & (y >= self.y0) & (y <= self.y1);
                let c = (self.cell_y(y) * self.nx + self.cell_x(x)).min(last_cell);
                let occupied = self.occupied.get(c).copied().unwrap_or(false) & inside;
                // k <= t < CHUNK, so both writes are in bounds; the slot is overwritten unless kept.
                picked[k] = t as u16;
                picked_cell[k] = c as u32;
                k += usize::from(occupied);
            }
            let base = chunk_no * CHUNK;
            for (&t, &c) in picked[..k].iter().zip(&picked_cell[..k]) {
                let Some(p) = chunk.get(usize::from(t)) else { continue };
                let [x, y, z] = p.xyz().map(f64::from);
                for &j in self.cell_list(c as usize) {
                    if test(j, x, y, z) {
                        hit(base + usize::from(t), j);
                    }
                }
            }
        }
    }
}

/// For every box, the indices of the points it contains (ascending), as
/// `boxes[j].contains(&xyz_f64(&points[i]), margin)` decides: boundary included, `margin` metres added on every
/// side (negative shrinks). Points beyond index `u32::MAX` are ignored.
#[must_use]
pub fn points_in_boxes<P: PointXyz>(points: &[P], boxes: &[Box3], margin: f64) -> Vec<Vec<u32>> {
    let grid = Binned::new(boxes, margin);
    let mut out = vec![Vec::new(); boxes.len()];
    let n = usize::try_from(u32::MAX).map_or(points.len(), |m| points.len().min(m.saturating_add(1)));
    grid.scan(&points[..n], |i, j| {
        if let (Some(list), Ok(i)) = (out.get_mut(j as usize), u32::try_from(i)) {
            list.push(i);
        }
    });
    out
}

/// For every box, how many points it contains (same semantics as [`points_in_boxes`], all points counted).
#[must_use]
pub fn count_points_in_boxes<P: PointXyz>(points: &[P], boxes: &[Box3], margin: f64) -> Vec<usize> {
    let grid = Binned::new(boxes, margin);
    let mut out = vec![0usize; boxes.len()];
    grid.scan(points, |_, j| {
        if let Some(c) = out.get_mut(j as usize) {
            *c += 1;
        }
    });
    out
}

/// For every point, the lowest index of a box containing it (same semantics as [`points_in_boxes`]), or `None`.
#[must_use]
pub fn box_index_per_point<P: PointXyz>(points: &[P], boxes: &[Box3], margin: f64) -> Vec<Option<u32>> {
    let grid = Binned::new(boxes, margin);
    let mut out: Vec<Option<u32>> = vec![None; points.len()];
    grid.scan(points, |i, j| {
        if let Some(slot) = out.get_mut(i)
            && slot.is_none_or(|f| j < f)
        {
            *slot = Some(j);
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::point::xyz_f64;

    fn brute(points: &[[f32; 3]], boxes: &[Box3], margin: f64) -> Vec<Vec<u32>> {
        boxes
            .iter()
            .map(|b| (0u32..).zip(points).filter(|(_, p)| b.contains(&xyz_f64(*p), margin)).map(|(i, _)| i).collect())
            .collect()
    }

    #[track_caller]
    fn check(points: &[[f32; 3]], boxes: &[Box3], margin: f64) {
        let want = brute(points, boxes, margin);
        assert_eq!(points_in_boxes(points, boxes, margin), want);
        let counts: Vec<usize> = want.iter().map(Vec::len).collect();
        assert_eq!(count_points_in_boxes(points, boxes, margin), counts);
        let first: Vec<Option<u32>> =
            (0u32..).zip(points).map(|(i, _)| want.iter().position(|l| l.contains(&i)).map(|j| j as u32)).collect();
        assert_eq!(box_index_per_point(points, boxes, margin), first);
    }

    #[test]
    fn boundary_and_margin() {
        let b = Box3::new([0.0, 0.0, 0.0], [2.0, 2.0, 2.0], 0.0);
        let pts = [[1.0f32, 0.0, 0.0], [1.0, 1.0, 1.0], [1.05, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.0, 1.2]];
        assert_eq!(points_in_boxes(&pts, &[b], 0.0), vec![vec![0, 1, 3]]);
        assert_eq!(points_in_boxes(&pts, &[b], 0.1), vec![vec![0, 1, 2, 3]]);
        assert_eq!(points_in_boxes(&pts, &[b], -0.5), vec![Vec::<u32>::new()]);
        for m in [0.0, 0.1, -0.5, 0.5] {
            check(&pts, &[b], m);
        }
    }

    #[test]
    fn overlapping_rotated_and_odd_boxes() {
        let mut pts = Vec::new();
        for i in -30..=30 {
            for j in -30..=30 {
                for k in [-1.0f32, 0.0, 0.7] {
                    pts.push([i as f32 * 0.25, j as f32 * 0.25, k]);
                }
            }
        }
        pts.push([f32::NAN, 0.0, 0.0]);
        pts.push([f32::INFINITY, 0.0, 0.0]);
        let boxes = [
            Box3::new([0.0, 0.0, 0.0], [4.0, 2.0, 1.5], 0.4),
            Box3::new([1.0, 0.5, 0.0], [4.0, 2.0, 1.5], -1.1),
            Box3::new([-5.0, 5.0, 0.0], [1.0, 1.0, 3.0], 0.0),
            Box3::new([0.0, 0.0, 0.0], [f64::INFINITY, 1.0, 1.0], 0.0),
            Box3::new([0.0, 0.0, 0.0], [3.0, 1.0, 1.0], f64::NAN),
            Box3::new([2.0, -2.0, 0.0], [0.0, 0.0, 0.0], 0.0),
            Box3::new([-2.0, -2.0, 0.0], [-1.0, 3.0, 1.0], 0.3),
        ];
        for m in [0.0, 0.25, -0.2, f64::INFINITY, f64::NAN] {
            check(&pts, &boxes, m);
        }
        check(&pts, &[], 0.0);
        check(&[], &boxes, 0.0);
    }
}
