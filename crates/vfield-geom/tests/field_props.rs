//! Invariants of the ray-constrained deformation (issue: workspace / vfield-geom, point 4).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use nalgebra::Point3;
use proptest::prelude::*;
use vfield_geom::Box3;
use vfield_geom::field::{Aggregation, FieldIndex, FieldParams, Slide, Variant, VectorField};
use vfield_geom::point::xyz_f64;
use vfield_geom::rng::SplitMix64;

fn arb_box() -> impl Strategy<Value = Box3> {
    (-40.0f64..40.0, -40.0f64..40.0, -2.0f64..0.5, 2.5f64..6.0, 1.2f64..2.2, 1.2f64..2.0, -3.2f64..3.2)
        .prop_map(|(x, y, z, l, w, h, yaw)| Box3::new([x, y, z], [l, w, h], yaw))
        .prop_filter("not on top of the sensor", |b| b.bev_distance() > 4.0)
}

fn arb_aggregation() -> impl Strategy<Value = Aggregation> {
    prop::sample::select(Aggregation::ALL.to_vec())
}

/// Points of which about half lie in the box, half around it.
fn scene(b: &Box3, n: usize, seed: u64) -> Vec<[f32; 4]> {
    let mut rng = SplitMix64::new(seed);
    (0..n)
        .map(|i| {
            let grow = if i % 2 == 0 { 0.5 } else { 1.6 };
            let q = Point3::new(
                rng.uniform(-grow, grow) * b.l(),
                rng.uniform(-grow, grow) * b.w(),
                rng.uniform(-grow, grow) * b.h(),
            );
            let p = b.velo_from_local(&q);
            [p.x as f32, p.y as f32, p.z as f32, i as f32]
        })
        .collect()
}

fn index(params: &FieldParams) -> FieldIndex {
    FieldIndex::new(params).expect("default lattice builds")
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(96))]

    #[test]
    fn keeps_count_and_order_and_leaves_outside_bitwise(
        b in arb_box(), seed in 0u64..1000, agg in arb_aggregation(), k in 1usize..4, ray in any::<bool>()
    ) {
        let params = FieldParams { aggregation: agg, k, ray_constraint: ray, ..FieldParams::default() };
        let idx = index(&params);
        let field = VectorField::random_uniform(idx.lattice(), params.eps, seed);
        let before = scene(&b, 300, seed);
        let mut after = before.clone();
        let plan = idx.deform(&field, &mut after, &b, &Point3::origin(), &params).unwrap();
        prop_assert_eq!(after.len(), before.len());
        for (i, (p, q)) in before.iter().zip(&after).enumerate() {
            // order kept: the 4th channel carries the index and is never touched
            prop_assert_eq!(p[3].to_bits(), q[3].to_bits());
            prop_assert_eq!(q[3], i as f32);
            if !b.contains(&xyz_f64(p), 0.0) {
                prop_assert!(p.iter().zip(q).all(|(a, c)| a.to_bits() == c.to_bits()), "outside point {i} moved");
            }
        }
        prop_assert!(plan.point_indices.iter().all(|&i| b.contains(&xyz_f64(&before[i as usize]), 0.0)));
    }

    #[test]
    fn displacement_is_parallel_to_the_ray_and_within_eps(
        b in arb_box(), seed in 0u64..1000, agg in arb_aggregation(), eps in 0.05f64..0.6
    ) {
        let params = FieldParams { aggregation: agg, eps, ..FieldParams::default() };
        let idx = index(&params);
        // Deliberately larger than eps: the output clamp must hold on its own.
        let field = VectorField::random_uniform(idx.lattice(), 2.0 * eps, seed);
        let pts = scene(&b, 200, seed);
        let plan = idx.plan(&pts, &b, &Point3::origin(), &params);
        let m = plan.displacements(&field).unwrap();
        for (j, d) in m.iter().enumerate() {
            let p = xyz_f64(&pts[plan.point_indices[j] as usize]);
            let u = p.coords.normalize();
            let dv = nalgebra::Vector3::new(f64::from(d[0]), f64::from(d[1]), f64::from(d[2]));
            let cross = u.cross(&dv).norm();
            prop_assert!(cross <= 1e-6 * (1.0 + dv.norm()), "not along the ray: |u x m| = {cross}");
            prop_assert!(dv.norm() <= eps + 1e-6, "|m| = {} > eps {eps}", dv.norm());
        }
    }

    #[test]
    fn unleash_respects_eps_too(b in arb_box(), seed in 0u64..1000) {
        let params = FieldParams::default().with_variant(Variant::Unleash);
        let idx = index(&params);
        let mut field = VectorField::random_uniform(idx.lattice(), 1.0, seed);
        field.project_linf(params.eps);
        prop_assert!(field.linf_norm() <= params.eps as f32);
        let pts = scene(&b, 200, seed);
        let m = idx.plan(&pts, &b, &Point3::origin(), &params).displacements(&field).unwrap();
        prop_assert!(m.iter().all(|d| (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() <= params.eps as f32 + 1e-6));
    }

    #[test]
    fn deform_reusing_equals_deform(b in arb_box(), seed in 0u64..1000, agg in arb_aggregation(), k in 1usize..4) {
        let params = FieldParams { aggregation: agg, k, ..FieldParams::default() };
        let idx = index(&params);
        let field = VectorField::random_uniform(idx.lattice(), params.eps, seed);
        let before = scene(&b, 200, seed);
        let (mut a, mut c) = (before.clone(), before.clone());
        let plan = idx.deform(&field, &mut a, &b, &Point3::origin(), &params).unwrap();
        // a scratch plan left over from another object must not leak into the next one
        let other = Box3::new([5.0, 5.0, 0.0], [4.0, 2.0, 1.5], 1.0);
        let mut scratch = idx.plan(&scene(&other, 50, seed + 1), &other, &Point3::origin(), &params);
        idx.deform_reusing(&field, &mut c, &b, &Point3::origin(), &params, &mut scratch).unwrap();
        prop_assert_eq!(a, c);
        prop_assert_eq!(plan, scratch);
    }

    #[test]
    fn zero_field_is_identity(b in arb_box(), seed in 0u64..1000, agg in arb_aggregation(), ray in any::<bool>()) {
        let params = FieldParams { aggregation: agg, ray_constraint: ray, ..FieldParams::default() };
        let idx = index(&params);
        let before = scene(&b, 200, seed);
        let mut after = before.clone();
        idx.deform(&VectorField::zeros(idx.lattice()), &mut after, &b, &Point3::origin(), &params).unwrap();
        prop_assert_eq!(before, after);
    }

    #[test]
    fn scaled_copy_uses_the_same_roots_and_weights(
        b in arb_box(), seed in 0u64..1000, s in 0.6f64..1.8, k in 1usize..4
    ) {
        let params = FieldParams { k, aggregation: Aggregation::InverseDistance, ..FieldParams::default() };
        let idx = index(&params);
        let pts = scene(&b, 100, seed);
        let mut big = b;
        big.size *= s;
        // The same points scaled with the box, about its centre, in the box frame.
        let scaled: Vec<[f32; 4]> = pts
            .iter()
            .map(|p| {
                let q = b.local_from_velo(&xyz_f64(p));
                let w = big.velo_from_local(&Point3::from(q.coords * s));
                [w.x as f32, w.y as f32, w.z as f32, p[3]]
            })
            .collect();
        let inside: Vec<u32> = (0..pts.len() as u32)
            .filter(|&i| b.contains(&xyz_f64(&pts[i as usize]), -1e-4))
            .collect();
        let a = idx.plan_indices(&pts, &inside, &b, &Point3::origin(), &params);
        let c = idx.plan_indices(&scaled, &inside, &big, &Point3::origin(), &params);
        let mut differing = 0;
        for i in 0..a.len() {
            let (na, nc) = (&a.neighbours[i * a.k..(i + 1) * a.k], &c.neighbours[i * c.k..(i + 1) * c.k]);
            if na != nc {
                differing += 1;
            }
            for j in 0..a.k {
                if na[j] == nc[j] {
                    prop_assert!((a.weights[i * a.k + j] - c.weights[i * c.k + j]).abs() < 1e-3);
                }
            }
        }
        // f32 rounding may flip a near-tie; anything more is a bug.
        prop_assert!(differing * 50 <= a.len().max(1), "{differing} of {} points changed roots", a.len());
    }

    /// The chunked k <= 2 plan (SIMD-shaped, 16 points a chunk) against a reference built from the public
    /// pieces: containment by `Box3::contains`, roots by the kd-tree alone, weights by the formulas.
    #[test]
    fn chunked_plan_equals_the_kdtree_reference(
        b in arb_box(), n in 0usize..120, seed in 0u64..1000, agg in arb_aggregation(), k in 1usize..=2,
        margin in prop::sample::select(vec![0.0, 0.15]),
    ) {
        let params = FieldParams { k, aggregation: agg, box_margin: margin, ..FieldParams::default() };
        let idx = index(&params);
        let pts = scene(&b, n, seed);
        let origin = Point3::new(0.3, -0.2, 1.7);
        let plan = idx.plan(&pts, &b, &origin, &params);
        let k = params.effective_k();
        prop_assert_eq!(plan.k, k);
        let inside: Vec<u32> =
            (0..pts.len() as u32).filter(|&i| b.contains(&xyz_f64(&pts[i as usize]), margin)).collect();
        prop_assert_eq!(&plan.point_indices, &inside);
        prop_assert_eq!(plan.neighbours.len(), inside.len() * k);
        let mut tree = Vec::new();
        for (row, &i) in inside.iter().enumerate() {
            let p = xyz_f64(&pts[i as usize]);
            let q = idx.normalise(&b, &p);
            idx.nearest_roots_kdtree(q, k, &mut tree);
            let roots = &plan.neighbours[row * k..row * k + k];
            let dist = |r: u32| {
                let c = idx.lattice().roots()[r as usize];
                ((q[0] - c[0]).powi(2) + (q[1] - c[1]).powi(2) + (q[2] - c[2]).powi(2)).sqrt()
            };
            // The same distances in order (a root may differ only on a tie, to f32 rounding).
            for (j, &r) in roots.iter().enumerate() {
                prop_assert!((dist(r) - tree[j].1).abs() <= 1e-5, "point {i}: {roots:?} vs {tree:?}");
            }
            let d: Vec<f32> = roots.iter().map(|&r| dist(r)).collect();
            let want: Vec<f32> = match (agg, k) {
                (Aggregation::Nearest | Aggregation::Sum, _) => vec![1.0; k],
                (Aggregation::Average, _) => vec![1.0 / k as f32; k],
                (Aggregation::DistanceLiteral, _) => d.iter().map(|x| x / k as f32).collect(),
                (Aggregation::InverseDistance, _) => {
                    let inv: Vec<f32> = d.iter().map(|x| 1.0 / x.max(1e-6)).collect();
                    let s: f32 = inv.iter().sum();
                    inv.iter().map(|x| x / s).collect()
                }
            };
            for (w, e) in plan.weights[row * k..row * k + k].iter().zip(&want) {
                prop_assert!((w - e).abs() <= 1e-4 * (1.0 + e.abs()), "point {i}: weight {w} vs {e}");
            }
            let ray = (p - origin).normalize();
            let u = plan.rays[row];
            prop_assert!((0..3).all(|a| (f64::from(u[a]) - ray[a]).abs() < 1e-6), "ray {u:?} vs {ray:?}");
        }
    }

    /// A one-sided slide keeps the side it allows and nothing else: along the ray, `away` is `max(d, 0)` and
    /// `toward` `min(d, 0)` of the two-sided displacement's component `d`; across it (unprojected fields) every
    /// slide moves a point the same. So with the ray constraint the two sides add up to the paper's field, clamp
    /// included (each point is moved by at most one of them).
    #[test]
    fn one_sided_slides_split_the_two_sided_one(
        b in arb_box(), seed in 0u64..1000, agg in arb_aggregation(), k in 1usize..4, ray in any::<bool>()
    ) {
        // The clamp only where it commutes with the split (ray on); off otherwise.
        let base = FieldParams { aggregation: agg, k, ray_constraint: ray, clamp: ray, ..FieldParams::default() };
        let idx = index(&base);
        let field = VectorField::random_uniform(idx.lattice(), base.eps, seed);
        let points = scene(&b, 300, seed);
        let origin = Point3::new(0.0, 0.0, 0.3);
        let moved = |slide: Slide| {
            let p = FieldParams { slide, ..base };
            let plan = idx.plan(&points, &b, &origin, &p);
            let m = plan.displacements(&field).unwrap();
            (plan, m)
        };
        let (plan, both) = moved(Slide::Both);
        let (plan_a, away) = moved(Slide::Away);
        let (_, toward) = moved(Slide::Toward);
        prop_assert_eq!(&plan_a.point_indices, &plan.point_indices);
        let dot = |m: &[f32; 3], u: &[f32; 3]| m[0] * u[0] + m[1] * u[1] + m[2] * u[2];
        let (mut kept_a, mut kept_t) = (0, 0);
        for (i, u) in plan.rays.iter().enumerate() {
            let (mb, ma, mt) = (both[i], away[i], toward[i]);
            let d = dot(&mb, u);
            prop_assert!(dot(&ma, u) >= -1e-6 && dot(&mt, u) <= 1e-6, "point {i}: {ma:?} {mt:?} along {u:?}");
            prop_assert!((dot(&ma, u) - d.max(0.0)).abs() <= 1e-6, "point {i}: away {ma:?} vs {mb:?}");
            prop_assert!((dot(&mt, u) - d.min(0.0)).abs() <= 1e-6, "point {i}: toward {mt:?} vs {mb:?}");
            for a in 0..3 {
                let across = |m: &[f32; 3]| m[a] - dot(m, u) * u[a];
                prop_assert!((across(&ma) - across(&mb)).abs() <= 1e-6 && (across(&mt) - across(&mb)).abs() <= 1e-6);
                if ray {
                    prop_assert!((ma[a] + mt[a] - mb[a]).abs() <= 1e-6, "point {i}: {ma:?} + {mt:?} vs {mb:?}");
                }
            }
            kept_a += usize::from(d > 1e-4);
            kept_t += usize::from(d < -1e-4);
        }
        if plan.len() >= 40 {
            prop_assert!(kept_a > 0 && kept_t > 0, "a random field moves points both ways ({kept_a}, {kept_t})");
        }
    }

    #[test]
    fn lattice_fast_path_agrees_with_kiddo(
        x in -3.5f32..3.5, y in -1.5f32..1.5, z in -1.5f32..1.5, k in 1usize..=8
    ) {
        let params = FieldParams::default();
        let idx = index(&params);
        let (mut fast, mut tree) = (Vec::new(), Vec::new());
        idx.nearest_roots([x, y, z], k, &mut fast);
        idx.nearest_roots_kdtree([x, y, z], k, &mut tree);
        prop_assert_eq!(fast.len(), tree.len());
        for (f, t) in fast.iter().zip(&tree) {
            // same distances in order (roots may differ only on exact ties)
            prop_assert!((f.1 - t.1).abs() <= 1e-5, "{fast:?} vs {tree:?}");
        }
        if fast.len() > 1 && (tree[0].1 - tree[1].1).abs() > 1e-5 {
            prop_assert_eq!(fast[0].0, tree[0].0);
        }
    }
}

#[test]
fn literal_distance_weights_are_d_over_k() {
    let params = FieldParams { aggregation: Aggregation::DistanceLiteral, k: 2, ..FieldParams::default() };
    let idx = index(&params);
    let b = Box3::new([12.0, -2.0, -0.9], [4.6, 1.8, 1.6], 0.0); // equal to B_o: no scaling
    let pts = vec![[12.05f32, -2.03, -0.88, 0.0]];
    let plan = idx.plan(&pts, &b, &Point3::origin(), &params);
    let mut found = Vec::new();
    idx.nearest_roots(idx.normalise(&b, &xyz_f64(&pts[0])), 2, &mut found);
    assert_eq!(plan.neighbours, found.iter().map(|f| f.0).collect::<Vec<_>>());
    for (w, f) in plan.weights.iter().zip(&found) {
        assert!((w - f.1 / 2.0).abs() < 1e-7, "{w} vs {}", f.1 / 2.0);
    }
}

/// A box so thin that its normalised coordinates overflow f32: the fast path hands such points to the general
/// search (no panic, every point planned with k roots inside the lattice).
#[test]
fn degenerate_box_with_margin_is_planned_without_panic() {
    let params = FieldParams { box_margin: 0.05, ..FieldParams::default() };
    let idx = index(&params);
    let b = Box3::new([10.0, 0.0, 0.0], [1e-40, 1e-40, 1e-40], 0.0);
    let pts: Vec<[f32; 4]> = (0..40).map(|i| [10.0 + 0.001 * i as f32, 0.0, 0.0, 0.0]).collect();
    let plan = idx.plan(&pts, &b, &Point3::origin(), &params);
    assert!(!plan.is_empty());
    assert_eq!(plan.neighbours.len(), plan.len() * plan.k);
    assert!(plan.neighbours.iter().all(|&r| (r as usize) < idx.lattice().len()));
}

#[test]
fn point_at_sensor_origin_does_not_move() {
    let params = FieldParams::default();
    let idx = index(&params);
    let b = Box3::new([0.0, 0.0, 0.0], [4.0, 2.0, 2.0], 0.0);
    let mut pts = vec![[0.0f32, 0.0, 0.0, 1.0]];
    let field = VectorField { vectors: vec![[0.2, 0.2, 0.2]; idx.lattice().len()] };
    idx.deform(&field, &mut pts, &b, &Point3::origin(), &params).unwrap();
    assert_eq!(pts[0], [0.0, 0.0, 0.0, 1.0]);
}

#[test]
fn wrong_field_length_is_an_error() {
    let params = FieldParams::default();
    let idx = index(&params);
    let b = Box3::new([10.0, 0.0, 0.0], [4.0, 2.0, 2.0], 0.0);
    let mut pts = vec![[10.0f32, 0.0, 0.0, 1.0]];
    let field = VectorField { vectors: vec![[0.0; 3]; 10] };
    assert!(idx.deform(&field, &mut pts, &b, &Point3::origin(), &params).is_err());
}
