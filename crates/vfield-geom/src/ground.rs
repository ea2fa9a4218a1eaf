//! The ground plane of a scene, fitted to its own points: what GT sampling sets sampled objects down on when a
//! dataset has no road-plane files (KITTI's `planes/`). Geometry on LiDAR points alone, so it lives here.

use crate::box3::Box3;

/// A ground plane `z = c0 + c1 x + c2 y` in the sensor frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundPlane {
    /// `[c0, c1, c2]`.
    pub coefficients: [f64; 3],
}

impl GroundPlane {
    /// The plane's height at `(x, y)`.
    #[must_use]
    pub fn height_at(&self, x: f64, y: f64) -> f64 {
        let [c0, c1, c2] = self.coefficients;
        c0 + c1 * x + c2 * y
    }
}

/// Side of the cells whose lowest points the ground plane is fitted to, metres.
const GROUND_CELL_M: f32 = 1.5;
/// Fewest points a cell needs to take part, and fewest cells for a plane.
const GROUND_CELL_POINTS: u32 = 3;
const GROUND_MIN_CELLS: usize = 10;
/// After the first fit, the cells kept are those from 0.5 m below to this far above the plane, metres.
const GROUND_BAND_M: f64 = 0.05;

/// The scene's ground plane, fitted to the lowest point of each 1.5 m cell (points inside `boxes` left out) by
/// least squares with outlier rejection: the first fit keeps the lowest 20 % of the cells (by residual), the next
/// ones (until the kept set stops changing, at most 20 rounds) those from 0.5 m below to 5 cm above the plane, so
/// kerbs, verges, walls, vegetation and occluded cells do not lift it. The frame-wide counterpart of KITTI's
/// road-plane files (one plane per frame). On the simulator's streets (tilted ground with bumps, camera-view points
/// as training loads them) 97 % of the labelled cars' box bottoms lie within 5.5 cm of it: `cargo run --release -p
/// vfield-detect --example ground_check -- DIR SPLIT FRAMES` (numbers in `docs/METHOD.md`). `None` with fewer than
/// 10 usable cells.
#[must_use]
pub fn ground_plane(points: &[[f32; 4]], boxes: &[Box3]) -> Option<GroundPlane> {
    if points.is_empty() {
        return None;
    }
    let in_box = crate::inbox::box_index_per_point(points, boxes, 0.0);
    let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
    for p in points.iter().filter(|p| p[0].is_finite() && p[1].is_finite() && p[2].is_finite()) {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    if !(lo[0] <= hi[0] && lo[1] <= hi[1]) {
        return None;
    }
    // At most 1024 cells a side: stray far points land in the edge cells instead of growing the grid.
    let cells = |k: usize| (((hi[k] - lo[k]) / GROUND_CELL_M) as usize + 1).min(1024);
    let (nx, ny) = (cells(0), cells(1));
    // Per cell: its lowest point and how many points fell in it.
    let mut lowest: Vec<([f32; 3], u32)> = vec![([0.0, 0.0, f32::INFINITY], 0); nx * ny];
    for (p, inside) in points.iter().zip(&in_box) {
        if inside.is_some() || !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite()) {
            continue;
        }
        let ix = (((p[0] - lo[0]) / GROUND_CELL_M) as usize).min(nx - 1);
        let iy = (((p[1] - lo[1]) / GROUND_CELL_M) as usize).min(ny - 1);
        let c = &mut lowest[iy * nx + ix];
        c.1 += 1;
        if p[2] < c.0[2] {
            c.0 = [p[0], p[1], p[2]];
        }
    }
    let pts: Vec<[f64; 3]> = lowest
        .iter()
        .filter(|c| c.1 >= GROUND_CELL_POINTS)
        .map(|c| [f64::from(c.0[0]), f64::from(c.0[1]), f64::from(c.0[2])])
        .collect();
    if pts.len() < GROUND_MIN_CELLS {
        return None;
    }
    let mut keep = vec![true; pts.len()];
    let mut plane = None;
    for round in 0..20 {
        let Some(fit) = fit_plane(&pts, &keep) else { break };
        plane = Some(fit);
        let residual: Vec<f64> = pts.iter().map(|p| p[2] - fit.height_at(p[0], p[1])).collect();
        // The first round keeps the lowest fifth of the cells (however far the plain fit is from them), the next
        // ones a band around the plane.
        let next: Vec<bool> = if round == 0 {
            let mut r = residual.clone();
            r.sort_by(f64::total_cmp);
            let upper = r[(r.len() * 2) / 10];
            residual.iter().map(|r| *r <= upper).collect()
        } else {
            residual.iter().map(|r| *r < GROUND_BAND_M && *r > -0.5).collect()
        };
        if next == keep || next.iter().filter(|k| **k).count() < GROUND_MIN_CELLS {
            break;
        }
        keep = next;
    }
    plane
}

/// Least-squares plane through the kept points (normal equations); `None` when they are too few or collinear.
fn fit_plane(pts: &[[f64; 3]], keep: &[bool]) -> Option<GroundPlane> {
    let mut ata = nalgebra::Matrix3::<f64>::zeros();
    let mut atb = nalgebra::Vector3::<f64>::zeros();
    let mut n = 0usize;
    for (p, _) in pts.iter().zip(keep).filter(|(_, k)| **k) {
        let a = nalgebra::Vector3::new(1.0, p[0], p[1]);
        ata += a * a.transpose();
        atb += a * p[2];
        n += 1;
    }
    if n < 3 {
        return None;
    }
    let c = ata.lu().solve(&atb)?;
    c.iter().all(|v| v.is_finite()).then_some(GroundPlane { coefficients: [c[0], c[1], c[2]] })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    /// A car's side facing the sensor: a 20 x 15 grid over its near long face.
    fn car_side(b: &Box3) -> Vec<[f32; 4]> {
        let mut out = Vec::new();
        for i in 0..20 {
            for j in 0..15 {
                let q = Point3::new(
                    b.l() * (f64::from(i) / 19.0 - 0.5) * 0.9,
                    -0.5 * b.w(),
                    b.h() * (f64::from(j) / 14.0 - 0.5) * 0.9,
                );
                let p = b.velo_from_local(&q);
                out.push([p.x as f32, p.y as f32, p.z as f32, 0.3]);
            }
        }
        out
    }

    /// A 24 x 24 m ground patch around `(x, y)`, height `z` there and tilted by `slope` along x, with a wall of
    /// taller points and a bush beside it.
    fn ground_patch(x: f32, y: f32, z: f32, slope: f32) -> Vec<[f32; 4]> {
        let mut p = Vec::new();
        for i in 0..60 {
            for j in 0..60 {
                let (dx, dy) = (i as f32 * 0.4 - 12.0, j as f32 * 0.4 - 12.0);
                p.push([x + dx, y + dy, z + slope * dx + 0.01 * ((i * 7 + j * 3) % 5) as f32, 0.1]);
            }
        }
        p.extend((0..400).map(|k| [x + 6.0, y - 8.0 + k as f32 * 0.04, z + 0.3 + (k % 10) as f32 * 0.2, 0.4]));
        p.extend((0..100).map(|k| [x - 5.0 + (k % 5) as f32 * 0.1, y + 6.0, z + 0.4 + (k / 5) as f32 * 0.05, 0.2]));
        p
    }

    #[test]
    fn ground_plane_fits_the_lowest_layer_not_walls_or_cars() {
        let car = Box3::new([20.0, 2.0, -1.23 + 0.75], [4.0, 1.7, 1.5], 0.3);
        let mut points = ground_patch(20.0, 2.0, -1.23, 0.02);
        points.extend(car_side(&car));
        let g = ground_plane(&points, &[car]).unwrap();
        for (x, y) in [(20.0, 2.0), (10.0, -8.0), (30.0, 12.0)] {
            let want = -1.23 + 0.02 * (x - 20.0);
            assert!((g.height_at(x, y) - want).abs() < 0.03, "({x}, {y}): {} vs {want}", g.height_at(x, y));
        }
        assert!(ground_plane(&points[..5], &[]).is_none());
        assert!(ground_plane(&[], &[]).is_none());
    }
}
