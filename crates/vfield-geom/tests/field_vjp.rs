//! The differentiable field: [`DeformPlan::vjp`] is the exact adjoint of [`DeformPlan::displacements`] for every
//! aggregation, k in {1, 2, 3}, ray projection on and off, the displacement clamp on and off, every slide. Checked against
//! central finite differences of a random linear objective of the displacements, along random directions.

#![allow(clippy::unwrap_used)] // test helpers outside #[test] functions

use nalgebra::Point3;
use proptest::prelude::*;
use vfield_geom::field::{Aggregation, FieldIndex, FieldParams, Slide, VectorField};
use vfield_geom::rng::SplitMix64;
use vfield_geom::{Box3, DeformPlan};

fn car_points(b: &Box3, n: usize, seed: u64) -> Vec<[f32; 4]> {
    let mut rng = SplitMix64::new(seed);
    (0..n)
        .map(|_| {
            let q = Point3::new(rng.uniform(-1.9, 1.9), rng.uniform(-0.75, 0.75), rng.uniform(-0.7, 0.7));
            let p = b.velo_from_local(&q);
            [p.x as f32, p.y as f32, p.z as f32, 0.3]
        })
        .collect()
}

/// `L(v) = sum_i c_i . m_i(v)` in f64 over f32 displacements.
fn objective(plan: &DeformPlan, field: &VectorField, c: &[[f32; 3]]) -> f64 {
    let m = plan.displacements(field).unwrap();
    m.iter().zip(c).map(|(m, c)| (0..3).map(|d| f64::from(m[d]) * f64::from(c[d])).sum::<f64>()).sum()
}

fn shifted(field: &VectorField, dir: &[f64], h: f64) -> VectorField {
    let mut f = field.clone();
    for (k, v) in f.vectors.iter_mut().flat_map(|v| v.iter_mut()).enumerate() {
        *v = (f64::from(*v) + h * dir[k]) as f32;
    }
    f
}

fn check(
    aggregation: Aggregation,
    k: usize,
    ray: bool,
    clamp: bool,
    slide: Slide,
    seed: u64,
) -> Result<(), TestCaseError> {
    // eps well below the vectors' amplitude, so the clamp rescales many points when it is on.
    let params = FieldParams { aggregation, k, ray_constraint: ray, clamp, slide, eps: 0.08, ..FieldParams::default() };
    let index = FieldIndex::new(&params).unwrap();
    let b = Box3::new([11.0, 3.0, -0.9], [4.1, 1.7, 1.5], 0.7);
    let points = car_points(&b, 150, seed);
    let plan = index.plan(&points, &b, &Point3::new(0.0, 0.0, 0.2), &params);
    prop_assert_eq!(plan.len(), 150);
    let field = VectorField::random_uniform(index.lattice(), 0.3, seed ^ 7);
    let mut rng = SplitMix64::new(seed ^ 11);
    // The objective leaves out the points whose unclamped displacement lies within 1 cm of eps: the clamp has a
    // kink there, and a finite-difference step that crosses it measures another derivative.
    // A one-sided slide has a kink where the displacement's component along the ray is 0: those within 1 mm
    // are left out too.
    let unclamped = DeformPlan { clamp: false, ..plan.clone() }.displacements(&field).unwrap();
    let free = DeformPlan { clamp: false, ray_constraint: false, slide: Slide::Both, ..plan.clone() }
        .displacements(&field)
        .unwrap();
    let along: Vec<f32> = free.iter().zip(&plan.rays).map(|(m, u)| m[0] * u[0] + m[1] * u[1] + m[2] * u[2]).collect();
    let clipped = along.iter().filter(|&&d| !slide.passes(f64::from(d))).count();
    if slide != Slide::Both {
        prop_assert!(clipped >= 10 && clipped + 10 <= along.len(), "{clipped} clipped: a side would go untested");
    }
    let c: Vec<[f32; 3]> = unclamped
        .iter()
        .zip(&along)
        .map(|(m, d)| {
            let n = (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]).sqrt();
            let kink = (clamp && (n - 0.08).abs() < 0.01) || (slide != Slide::Both && d.abs() < 1e-3);
            let w = if kink { 0.0 } else { 1.0 };
            [0.0; 3].map(|_: f32| w * rng.normal() as f32)
        })
        .collect();
    let rescaled = unclamped.iter().filter(|m| (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]).sqrt() > 0.09).count();
    // (The literal distance weights shrink displacements to a fraction of the vectors: few reach eps there.)
    if aggregation != Aggregation::DistanceLiteral {
        prop_assert!(rescaled >= 10, "only {rescaled} points beyond eps: the clamp would go untested");
    }
    let mut grad = vec![0.0f64; 3 * field.vectors.len()];
    plan.vjp(&field, &c, &mut grad).unwrap();
    // Directions supported on the roots the plan uses, so the finite difference sees all of its change.
    let mut used = vec![false; field.vectors.len()];
    for &r in &plan.neighbours {
        used[r as usize] = true;
    }
    prop_assert!(grad.iter().enumerate().all(|(i, g)| used[i / 3] || *g == 0.0), "gradient outside the used roots");
    for trial in 0..3 {
        let dir: Vec<f64> = (0..grad.len())
            .map(|i| if used[i / 3] { if trial == 0 { grad[i] } else { rng.normal() } } else { 0.0 })
            .collect();
        let norm = dir.iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-12);
        let dir: Vec<f64> = dir.iter().map(|x| x / norm).collect();
        let h = 1e-3;
        let fd = (objective(&plan, &shifted(&field, &dir, h), &c) - objective(&plan, &shifted(&field, &dir, -h), &c))
            / (2.0 * h);
        let ad: f64 = grad.iter().zip(&dir).map(|(g, d)| g * d).sum();
        let scale = grad.iter().map(|g| g * g).sum::<f64>().sqrt().max(1e-9);
        prop_assert!(
            (fd - ad).abs() <= 2e-3 * scale,
            "{} k {k} ray {ray} clamp {clamp} slide {}, direction {trial}: vjp {ad} vs finite difference {fd} (|grad| {scale})",
            aggregation.name(),
            slide.name()
        );
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 4, ..ProptestConfig::default() })]
    #[test]
    fn vjp_matches_finite_differences(seed in 0u64..1_000_000) {
        for aggregation in Aggregation::ALL {
            for k in 1..=3 {
                for ray in [true, false] {
                    for clamp in [true, false] {
                        for slide in Slide::ALL {
                            check(aggregation, k, ray, clamp, slide, seed)?;
                        }
                    }
                }
            }
        }
    }
}

/// The clamp is what makes the clamp-on and clamp-off gradients differ: with eps above every displacement they
/// agree exactly, with a small eps they do not.
#[test]
fn the_clamp_changes_the_gradient_only_where_it_rescales() {
    let b = Box3::new([11.0, 3.0, -0.9], [4.1, 1.7, 1.5], 0.7);
    let points = car_points(&b, 80, 3);
    let grad_of = |eps: f64, clamp: bool| {
        let params = FieldParams { eps, clamp, aggregation: Aggregation::Sum, k: 3, ..FieldParams::default() };
        let index = FieldIndex::new(&params).unwrap();
        let plan = index.plan(&points, &b, &Point3::origin(), &params);
        let field = VectorField::random_uniform(index.lattice(), 0.3, 5);
        let mut g = vec![0.0; 3 * field.vectors.len()];
        plan.vjp(&field, &vec![[1.0, -0.5, 0.25]; plan.len()], &mut g).unwrap();
        g
    };
    assert_eq!(grad_of(10.0, true), grad_of(10.0, false));
    assert_ne!(grad_of(0.05, true), grad_of(0.05, false));
    // A gradient of the wrong length is an error, not a panic.
    let params = FieldParams::default();
    let index = FieldIndex::new(&params).unwrap();
    let plan = index.plan(&points, &b, &Point3::origin(), &params);
    let field = VectorField::zeros(index.lattice());
    let mut g = vec![0.0; 3 * field.vectors.len()];
    assert!(plan.vjp(&field, &[[0.0; 3]], &mut g).is_err());
}
