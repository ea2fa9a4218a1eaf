//! Train-step benchmark: pillar features + forward + backward (+ the AdamW step) on one synthetic KITTI-like frame,
//! per profile, on burn-flex (and on the other backends compiled in). `VFIELD_BENCH_PROFILES=small,kitti` picks
//! the profiles (default `tiny,small,kitti`; a `.toml` path loads that config), `VFIELD_BENCH_BACKENDS=flex,cpu,wgpu` the backends.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use burn::optim::GradientsParams;
use burn::prelude::*;
use common::keep_freed_memory;
use criterion::{Criterion, criterion_group, criterion_main};
use vfield_detect::augment::Sample;
use vfield_detect::targets::GtBox;
use vfield_detect::train::device_by_name;
use vfield_detect::{Config, Detector, PointBatch, PointPillars};
use vfield_geom::Box3;
use vfield_geom::rng::SplitMix64;

/// About 20k points like a KITTI frame cropped to the camera view: ground, walls and a dozen cars.
fn frame(cfg: &Config, seed: u64) -> Sample {
    let r = cfg.model.voxel.range_m;
    let mut rng = SplitMix64::new(seed);
    let mut points = Vec::new();
    for _ in 0..14000 {
        let x = rng.uniform(f64::from(r[0]), f64::from(r[3]));
        let y = rng.uniform(f64::from(r[1]), f64::from(r[4])) * (x / f64::from(r[3])).min(1.0);
        points.push([x as f32, y as f32, (-1.73 + 0.02 * rng.normal()) as f32, 0.2]);
    }
    let mut boxes = Vec::new();
    for k in 0..12 {
        let x = f64::from(r[0]) + 5.0 + (f64::from(r[3]) - f64::from(r[0]) - 10.0) * (k as f64 + 0.5) / 12.0;
        let y = rng.uniform(f64::from(r[1]) * 0.5, f64::from(r[4]) * 0.5);
        let b = Box3::new([x, y, -0.95], [3.9, 1.6, 1.56], rng.uniform(-3.1, 3.1));
        for _ in 0..500 {
            let q = nalgebra::Point3::new(rng.uniform(-1.95, 1.95), rng.uniform(-0.8, 0.8), rng.uniform(-0.78, 0.78));
            let p = b.velo_from_local(&q);
            points.push([p.x as f32, p.y as f32, p.z as f32, 0.5]);
        }
        boxes.push(b);
    }
    Sample { id: "bench".into(), points, classes: vec![0; boxes.len()], boxes }
}

fn bench(c: &mut Criterion) {
    keep_freed_memory();
    let profiles = std::env::var("VFIELD_BENCH_PROFILES").unwrap_or_else(|_| "tiny,small,kitti".into());
    let backends = std::env::var("VFIELD_BENCH_BACKENDS").unwrap_or_else(|_| "flex".into());
    let mut group = c.benchmark_group("train_step");
    group.sample_size(10);
    for backend in backends.split(',') {
        let Ok(base) = device_by_name(backend) else {
            eprintln!("backend {backend} not compiled in, skipped");
            continue;
        };
        for profile in profiles.split(',') {
            // A profile is a built-in name or the path of a TOML config (for trying a profile's sizes).
            let cfg = if profile.ends_with(".toml") {
                Config::load(std::path::Path::new(profile)).unwrap()
            } else {
                Config::builtin(profile).unwrap()
            };
            let device = base.clone().autodiff();
            device.seed(0);
            let mut model = PointPillars::new(&cfg.model, &device).unwrap();
            let mut optim = burn::optim::AdamWConfig::new().init();
            let s = frame(&cfg, 1);
            let frames = vec![s.points.clone()];
            let gt: Vec<Vec<GtBox>> = vec![s.boxes.iter().map(|b| GtBox::from_box3(b, 0)).collect()];
            let targets = model.targets(&gt);
            let vox = model.meta().grid.voxelize(&s.points, cfg.model.voxel.max_pillars_train);
            let pillars = vox.len();
            let mean_points = vox.counts.iter().map(|c| *c as usize).sum::<usize>() / pillars.max(1);
            let positives: usize = targets.iter().map(|t| t.positives().len()).sum();
            eprintln!(
                "{backend}/{profile}: {} points, {pillars} pillars, {} anchors, {positives} positives \
                 (torch: scripts/torch_pointpillars_step.py --profile {profile} --pillars {pillars} --points {mean_points} --positives {positives})",
                s.points.len(),
                model.meta().anchors.len()
            );
            group.bench_function(format!("{backend}/{profile}/features+forward+backward+step"), |bch| {
                bch.iter(|| {
                    let (out, _) = model.forward_raw(&PointBatch { frames: &frames, training: true }, None).unwrap();
                    let loss = model.loss(&out, &targets).total;
                    let grads = GradientsParams::from_grads(loss.backward(), &model);
                    model = optim.step(1e-4, model.clone(), grads);
                });
            });
            let inference = model.valid();
            group.bench_function(format!("{backend}/{profile}/inference (predict)"), |bch| {
                bch.iter(|| inference.predict(&PointBatch::new(&frames)).unwrap());
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
