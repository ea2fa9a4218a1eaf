//! Hot paths of the field: planning (box normalisation + k-NN + weights) and applying a field to one car.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::Point3;
use std::hint::black_box;
use vfield_geom::Box3;
use vfield_geom::field::{FieldIndex, FieldParams, VectorField};
use vfield_geom::rng::SplitMix64;

/// A car of `n` points on its visible faces, 15 m ahead and a little to the left.
fn car(n: usize, seed: u64) -> (Box3, Vec<[f32; 4]>) {
    let b = Box3::new([15.0, 3.0, -0.95], [3.9, 1.6, 1.56], 0.4);
    let mut rng = SplitMix64::new(seed);
    let pts = (0..n)
        .map(|_| {
            let q = Point3::new(rng.uniform(-1.95, 1.95), rng.uniform(-0.8, 0.8), rng.uniform(-0.78, 0.78));
            let p = b.velo_from_local(&q);
            [p.x as f32, p.y as f32, p.z as f32, 0.3]
        })
        .collect();
    (b, pts)
}

fn bench_deform(c: &mut Criterion, tag: &str) {
    let params = FieldParams::default();
    let idx = FieldIndex::new(&params).unwrap();
    let field = VectorField::random_uniform(idx.lattice(), 0.3, 1);
    let (b, pts) = car(2000, 7);
    let origin = Point3::origin();
    let mut g = c.benchmark_group(format!("deform_car_2000pts_k2/{tag}"));
    g.throughput(Throughput::Elements(pts.len() as u64));
    g.bench_function("plan_and_apply", |bench| {
        bench.iter_batched_ref(
            || pts.clone(),
            // The plan is dropped inside the timed routine, as in a loader: criterion would otherwise keep a
            // whole batch of plans alive and every call would fault in fresh pages.
            |p| drop(black_box(idx.deform(&field, black_box(p), &b, &origin, &params).unwrap())),
            criterion::BatchSize::SmallInput,
        );
    });
    let mut scratch = idx.plan(&pts, &b, &origin, &params);
    g.bench_function("plan_and_apply_reusing_buffers", |bench| {
        bench.iter_batched_ref(
            || pts.clone(),
            |p| idx.deform_reusing(&field, black_box(p), &b, &origin, &params, &mut scratch).unwrap(),
            criterion::BatchSize::SmallInput,
        );
    });
    let plan = idx.plan(&pts, &b, &origin, &params);
    g.bench_function("apply_planned", |bench| {
        bench.iter_batched_ref(
            || pts.clone(),
            |p| plan.apply(&field, black_box(p)).unwrap(),
            criterion::BatchSize::SmallInput,
        );
    });
    g.finish();
}

fn wall(c: &mut Criterion) {
    bench_deform(c, "wall");
}

criterion_group!(wall_time, wall);
criterion_main!(wall_time);
