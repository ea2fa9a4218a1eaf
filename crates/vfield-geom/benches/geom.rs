//! Hot paths of the field: planning (box normalisation + k-NN + weights) and applying a field to one car.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::Point3;
use std::hint::black_box;

#[path = "support/bench_car.rs"]
mod support;
use support::bench_car;
use vfield_geom::field::{FieldIndex, FieldParams, VectorField};

fn bench_deform(c: &mut Criterion, tag: &str) {
    let params = FieldParams::default();
    let idx = FieldIndex::new(&params).unwrap();
    let field = VectorField::random_uniform(idx.lattice(), 0.3, 1);
    let (b, pts) = bench_car(2000, 7);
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
