//! Chamfer distance between two point sets, one-way and symmetric, as used by the Chamfer attack baseline
//! (the paper's supplementary: `L_adv + 0.1 * C(p + m, p)`, constrained `C < 0.3`).
//! Details: docs/METHOD.md, "vfield-geom's algorithms", `chamfer`.

use kiddo::{ImmutableKdTree, SquaredEuclidean};

#[inline]
fn dist(a: &[f32; 3], b: &[f32; 3]) -> f64 {
    let dx = f64::from(a[0]) - f64::from(b[0]);
    let dy = f64::from(a[1]) - f64::from(b[1]);
    let dz = f64::from(a[2]) - f64::from(b[2]);
    (dx * dx + dy * dy + dz * dz).sqrt()
}

fn all_finite(p: &[[f32; 3]]) -> bool {
    p.iter().all(|q| q.iter().all(|v| v.is_finite()))
}

/// Below this many pairs a plain double loop beats building a tree.
const BRUTE_FORCE_MAX_PAIRS: usize = 4096;

/// Sum over `x` of the distance to the nearest point of `y` (both non-empty, finite).
fn sum_nearest(x: &[[f32; 3]], y: &[[f32; 3]]) -> f64 {
    let brute =
        |x: &[[f32; 3]]| -> f64 { x.iter().map(|p| y.iter().map(|q| dist(p, q)).fold(f64::INFINITY, f64::min)).sum() };
    if x.len().saturating_mul(y.len()) <= BRUTE_FORCE_MAX_PAIRS {
        return brute(x);
    }
    // The tree only fails to build when `y` has more points than its u32 item ids can number; the quadratic
    // loop still gives the right answer then.
    let Ok(tree) = ImmutableKdTree::<f32, 3>::new_from_slice(y) else {
        return brute(x);
    };
    x.iter()
        .map(|p| {
            let nn = tree.query(p).nearest_one::<SquaredEuclidean<f32>>().execute();
            y.get(nn.item as usize).map_or(f64::INFINITY, |q| dist(p, q))
        })
        .sum()
}

/// One-way Chamfer distance `C(X, Y)`: the mean over `x` of the euclidean distance to its nearest point in `y`.
///
/// 0 for an empty `x`; `f64::INFINITY` for a non-empty `x` and an empty `y`; `f64::NAN` when any coordinate
/// is not finite.
#[must_use]
pub fn chamfer_one_way(x: &[[f32; 3]], y: &[[f32; 3]]) -> f64 {
    if !(all_finite(x) && all_finite(y)) {
        return f64::NAN;
    }
    if x.is_empty() {
        return 0.0;
    }
    if y.is_empty() {
        return f64::INFINITY;
    }
    sum_nearest(x, y) / x.len() as f64
}

/// Symmetric Chamfer distance `C(X, Y) + C(Y, X)` (the sum of the two one-way means, not their average).
///
/// 0 when both are empty, `f64::INFINITY` when exactly one is, `f64::NAN` for non-finite coordinates.
#[must_use]
pub fn chamfer_symmetric(x: &[[f32; 3]], y: &[[f32; 3]]) -> f64 {
    chamfer_one_way(x, y) + chamfer_one_way(y, x)
}

/// `C(X, Y)` against a fixed `Y` (the clean object of the Chamfer attack), with its gradient with respect to
/// `X`: `Y`'s tree is built once and serves every step of an optimisation.
#[derive(Debug)]
pub struct ChamferTo {
    y: Vec<[f32; 3]>,
    tree: Option<ImmutableKdTree<f32, 3>>,
}

impl ChamferTo {
    /// The target set `y`.
    #[must_use]
    pub fn new(y: &[[f32; 3]]) -> Self {
        let tree = (y.len() > 64).then(|| ImmutableKdTree::<f32, 3>::new_from_slice(y).ok()).flatten();
        Self { y: y.to_vec(), tree }
    }

    fn nearest(&self, p: &[f32; 3]) -> Option<&[f32; 3]> {
        match &self.tree {
            Some(t) => self.y.get(t.query(p).nearest_one::<SquaredEuclidean<f32>>().execute().item as usize),
            None => self.y.iter().min_by(|a, b| dist(p, a).total_cmp(&dist(p, b))),
        }
    }

    /// `C(x, Y)` (as [`chamfer_one_way`]) and `dC/dx_i = (x_i - y*(i)) / (|x_i - y*(i)| |X|)`, `y*(i)` the
    /// nearest point of `Y` (the subgradient 0 where `x_i` coincides with it). `(0, [])` for an empty `x`;
    /// an empty `Y` gives `INFINITY` and zero gradients.
    #[must_use]
    pub fn value_and_grad(&self, x: &[[f32; 3]]) -> (f64, Vec<[f64; 3]>) {
        if x.is_empty() {
            return (0.0, Vec::new());
        }
        if self.y.is_empty() {
            return (f64::INFINITY, vec![[0.0; 3]; x.len()]);
        }
        let n = x.len() as f64;
        let mut sum = 0.0;
        let grad = x
            .iter()
            .map(|p| {
                let Some(q) = self.nearest(p) else { return [0.0; 3] };
                let d = dist(p, q);
                sum += d;
                if d == 0.0 {
                    return [0.0; 3];
                }
                std::array::from_fn(|k| (f64::from(p[k]) - f64::from(q[k])) / (d * n))
            })
            .collect();
        (sum / n, grad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chamfer_gradient_matches_finite_differences() {
        let mut rng = crate::rng::SplitMix64::new(4);
        let mut pt = || -> [f32; 3] { std::array::from_fn(|_| rng.uniform(-1.0, 1.0) as f32) };
        let y: Vec<[f32; 3]> = (0..200).map(|_| pt()).collect();
        let x: Vec<[f32; 3]> = (0..30).map(|_| pt()).collect();
        let target = ChamferTo::new(&y);
        let (c, g) = target.value_and_grad(&x);
        assert!((c - chamfer_one_way(&x, &y)).abs() < 1e-9);
        for i in [0, 7, 29] {
            for k in 0..3 {
                let h = 1e-3f32;
                let mut a = x.clone();
                let mut b = x.clone();
                a[i][k] += h;
                b[i][k] -= h;
                let fd = (chamfer_one_way(&a, &y) - chamfer_one_way(&b, &y)) / (2.0 * f64::from(h));
                assert!((fd - g[i][k]).abs() < 2e-3, "point {i} axis {k}: {fd} vs {}", g[i][k]);
            }
        }
        // Brute force (few points) and the tree agree.
        let small = ChamferTo::new(&y[..10]);
        assert!((small.value_and_grad(&x).0 - chamfer_one_way(&x, &y[..10])).abs() < 1e-9);
        assert_eq!(ChamferTo::new(&[]).value_and_grad(&x).0, f64::INFINITY);
    }

    #[test]
    fn small_known_values() {
        let x = [[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0]];
        let y = [[0.0f32, 0.0, 2.0]];
        // distances 2 and sqrt(5)
        let want = 0.5 * (2.0 + 5f64.sqrt());
        assert!((chamfer_one_way(&x, &y) - want).abs() < 1e-12);
        // y -> x: nearest is (0,0,0), distance 2
        assert!((chamfer_one_way(&y, &x) - 2.0).abs() < 1e-12);
        assert!((chamfer_symmetric(&x, &y) - (want + 2.0)).abs() < 1e-12);
        assert_eq!(chamfer_one_way(&x, &x), 0.0);
    }

    #[test]
    fn edge_cases() {
        let x = [[0.0f32, 0.0, 0.0]];
        assert_eq!(chamfer_one_way(&[], &x), 0.0);
        assert_eq!(chamfer_one_way(&[], &[]), 0.0);
        assert_eq!(chamfer_one_way(&x, &[]), f64::INFINITY);
        assert_eq!(chamfer_symmetric(&x, &[]), f64::INFINITY);
        assert_eq!(chamfer_symmetric(&[], &[]), 0.0);
        assert!(chamfer_one_way(&[[f32::NAN, 0.0, 0.0]], &x).is_nan());
        assert!(chamfer_one_way(&x, &[[0.0, f32::INFINITY, 0.0]]).is_nan());
    }

    #[test]
    fn tree_path_matches_brute_force() {
        // Large enough for the kd-tree path, with duplicates in y.
        let mut rng = crate::rng::SplitMix64::new(3);
        let mut pt = || [rng.uniform(-5.0, 5.0) as f32, rng.uniform(-5.0, 5.0) as f32, rng.uniform(0.0, 2.0) as f32];
        let x: Vec<[f32; 3]> = (0..300).map(|_| pt()).collect();
        let mut y: Vec<[f32; 3]> = (0..200).map(|_| pt()).collect();
        y.extend_from_within(..50);
        let brute: f64 =
            x.iter().map(|p| y.iter().map(|q| dist(p, q)).fold(f64::INFINITY, f64::min)).sum::<f64>() / 300.0;
        let got = chamfer_one_way(&x, &y);
        assert!((got - brute).abs() <= 1e-6 * brute, "{got} vs {brute}");
    }
}
