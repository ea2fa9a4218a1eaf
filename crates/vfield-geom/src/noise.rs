//! Test-time point noise (supp. Table 11): remove or add a share of the points inside an object's box. It changes
//! the point count, so it is its own operation on a `Vec`, not a [`crate::Deformation`] (which never does).

use nalgebra::Point3;

use crate::box3::Box3;
use crate::point::xyz_f64;
use crate::rng::SplitMix64;

/// Remove (`fraction < 0`) or add (`fraction > 0`) `round(|fraction| * points in the box)` points of one object,
/// chosen with a seeded generator. Removal keeps the order of the rest; added points are uniform in the box, take
/// the intensity of a random point of the object, and are appended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointNoise {
    /// E.g. `-0.10` removes 10 %, `0.05` adds 5 %.
    pub fraction: f64,
}

/// What [`PointNoise::apply`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NoiseReport {
    /// Points appended.
    pub added: usize,
    /// Points removed.
    pub removed: usize,
}

impl PointNoise {
    /// Applies the noise to the points of `object` among `points`. An object without points gets none added.
    pub fn apply(&self, points: &mut Vec<[f32; 4]>, object: &Box3, rng: &mut SplitMix64) -> NoiseReport {
        let inside: Vec<usize> = (0..points.len()).filter(|&i| object.contains(&xyz_f64(&points[i]), 0.0)).collect();
        let count = (self.fraction.abs() * inside.len() as f64).round() as usize;
        let mut report = NoiseReport::default();
        if count == 0 || inside.is_empty() {
            return report;
        }
        if self.fraction < 0.0 {
            // Partial Fisher-Yates: the first `count` of a shuffled copy are removed.
            let mut pick = inside;
            let count = count.min(pick.len());
            for i in 0..count {
                let j = i + rng.below(pick.len() - i);
                pick.swap(i, j);
            }
            let mut drop = vec![false; points.len()];
            for &i in &pick[..count] {
                drop[i] = true;
            }
            let mut keep = drop.iter().map(|d| !d);
            points.retain(|_| keep.next().unwrap_or(true));
            report.removed = count;
        } else {
            for _ in 0..count {
                let q = Point3::new(
                    rng.uniform(-0.5, 0.5) * object.size.x,
                    rng.uniform(-0.5, 0.5) * object.size.y,
                    rng.uniform(-0.5, 0.5) * object.size.z,
                );
                let p = object.velo_from_local(&q);
                let intensity = points[inside[rng.below(inside.len())]][3];
                points.push([p.x as f32, p.y as f32, p.z as f32, intensity]);
            }
            report.added = count;
        }
        report
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_removes_and_adds_seeded() {
        let (b, pts) = crate::test_support::object_points();
        let run = |f: f64, seed: u64| {
            let mut p = pts.clone();
            let r = PointNoise { fraction: f }.apply(&mut p, &b, &mut SplitMix64::new(seed));
            (p, r)
        };
        let (p, r) = run(-0.10, 1);
        assert_eq!(r, NoiseReport { added: 0, removed: 20 });
        assert_eq!(p.len(), 181);
        assert_eq!(p.last(), Some(&[30.0, 0.0, 0.0, 1.0]));
        assert_eq!(run(-0.10, 1).0, p);
        let (p, r) = run(0.05, 2);
        assert_eq!(r, NoiseReport { added: 10, removed: 0 });
        assert_eq!(p.len(), 211);
        assert!(p[201..].iter().all(|q| b.contains(&xyz_f64(q), 1e-5)));
        // An empty box gets nothing.
        let mut far = vec![[30.0f32, 0.0, 0.0, 1.0]];
        assert_eq!(PointNoise { fraction: 0.5 }.apply(&mut far, &b, &mut SplitMix64::new(0)), NoiseReport::default());
    }
}
