//! The KITTI-val-sized evaluation (3,769 frames, ~15k ground truth, ~50 predictions per frame): the devkit's
//! three classes x three difficulties x 2D / BEV / 3D / AOS, overlaps included.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use criterion::{Criterion, criterion_group, criterion_main};
use vfield_eval::bootstrap::{BootstrapSpec, bootstrap, bootstrap_pairs};
use vfield_eval::synth::kitti_like;
use vfield_eval::{ClassSpec, Difficulty, EvalConfig, Metric, PreparedFrames, evaluate};

fn bench(c: &mut Criterion) {
    let frames = kitti_like(3769, 4, 50, 2022);
    let n_gt: usize = frames.iter().map(|f| f.gt.iter().filter(|o| !o.is_dont_care()).count()).sum();
    let n_dt: usize = frames.iter().map(|f| f.dt.len()).sum();
    eprintln!("val-sized set: {} frames, {n_gt} ground truth, {n_dt} predictions", frames.len());
    let classes = || ["Car", "Pedestrian", "Cyclist"].map(ClassSpec::kitti).to_vec();
    let devkit = EvalConfig::devkit(classes());
    let mut g = c.benchmark_group("kitti_val");
    g.sample_size(10);
    g.bench_function("devkit_3classes_3difficulties_4metrics", |b| b.iter(|| evaluate(&frames, &devkit).unwrap()));
    g.bench_function("overlaps_only", |b| b.iter(|| PreparedFrames::new(&frames, true).overlaps.len()));
    let full = EvalConfig::kitti(classes());
    g.bench_function("with_all_and_range_bins", |b| b.iter(|| evaluate(&frames, &full).unwrap()));
    g.finish();

    // The report's intervals: an out-of-domain set of 600 frames (about 2,400 cars), Car BEV / 3D at "all" and
    // "visible", 1000 resamples; and two detectors' sets resampled together (the paired differences).
    let ood = kitti_like(600, 4, 50, 7);
    let other = kitti_like(600, 4, 50, 8)
        .into_iter()
        .zip(&ood)
        .map(|(mut f, o)| {
            f.id.clone_from(&o.id);
            f.gt.clone_from(&o.gt);
            f
        })
        .collect::<Vec<_>>();
    let (a, b) = (PreparedFrames::new(&ood, false), PreparedFrames::new(&other, false));
    let cfg = EvalConfig {
        classes: vec![ClassSpec::kitti("Car")],
        metrics: vec![Metric::Bev, Metric::Box3d],
        difficulties: vec![Difficulty::All, Difficulty::Visible],
    };
    let spec = BootstrapSpec::default();
    let mut g = c.benchmark_group("bootstrap_600_frames");
    g.sample_size(10);
    g.bench_function("one_set_1000_resamples", |bn| bn.iter(|| bootstrap(&[&a], None, &cfg, &spec).unwrap()));
    g.bench_function("two_sets_paired_1000_resamples", |bn| {
        bn.iter(|| bootstrap(&[&a, &b], None, &cfg, &spec).unwrap());
    });
    // The bench's `paired-ROW` job on one test set: three seeds' (standard, row) pairs, six sets resampled together.
    g.bench_function("three_pairs_mean_difference_1000_resamples", |bn| {
        bn.iter(|| bootstrap_pairs(&[(&a, &b), (&b, &a), (&a, &b)], None, &cfg, &spec).unwrap());
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
