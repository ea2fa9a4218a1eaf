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

#[cfg(test)]
mod tests {
    use super::*;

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
