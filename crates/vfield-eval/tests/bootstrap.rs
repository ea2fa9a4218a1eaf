//! Bootstrap intervals over frames: deterministic for a seed and any thread count, degenerate where every
//! resample must give the same AP, narrower with more frames, and a paired difference that separates a
//! degraded detector from the original where the two sets' own intervals overlap.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use vfield_eval::bootstrap::{BootstrapSpec, bootstrap};
use vfield_eval::config::ClassSpec;
use vfield_eval::synth::kitti_like;
use vfield_eval::{Difficulty, EvalConfig, EvalFrame, Metric, PreparedFrames};

fn config() -> EvalConfig {
    EvalConfig {
        classes: vec![ClassSpec::kitti("Car")],
        metrics: vec![Metric::Bev, Metric::Box3d],
        difficulties: vec![Difficulty::Moderate, Difficulty::All, Difficulty::Visible],
    }
}

fn spec(resamples: usize) -> BootstrapSpec {
    BootstrapSpec { resamples, confidence: 0.9, seed: 7 }
}

/// Every prediction replaced by a copy of a ground-truth box (score 0.9): every AP is 100 on any resample.
fn perfect(frames: &[EvalFrame]) -> Vec<EvalFrame> {
    frames
        .iter()
        .map(|f| {
            let mut f = f.clone();
            f.dt =
                f.gt.iter()
                    .filter(|g| !g.is_dont_care())
                    .cloned()
                    .map(|mut g| {
                        g.score = 0.9;
                        g
                    })
                    .collect();
            f
        })
        .collect()
}

/// The same detector with every third detection of each frame dropped.
fn degraded(frames: &[EvalFrame]) -> Vec<EvalFrame> {
    frames
        .iter()
        .map(|f| {
            let mut f = f.clone();
            f.dt = f.dt.iter().enumerate().filter(|(j, _)| j % 3 != 0).map(|(_, d)| d.clone()).collect();
            f
        })
        .collect()
}

#[test]
fn same_seed_same_intervals_whatever_the_threads() {
    let frames = kitti_like(60, 4, 12, 3);
    let p = PreparedFrames::new(&frames, true);
    let a = bootstrap(&[&p], None, &config(), &spec(200)).unwrap();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let b = pool.install(|| bootstrap(&[&p], None, &config(), &spec(200)).unwrap());
    assert_eq!(a, b);
    let c = bootstrap(&[&p], None, &config(), &BootstrapSpec { seed: 8, ..spec(200) }).unwrap();
    assert_ne!(a, c, "another seed, other draws");
    // The point figures are the evaluation's; the interval holds them on a set this size.
    let e = p.evaluate(None, &config()).unwrap();
    assert_eq!(a.sets[0].len(), e.rows.len());
    for (r, row) in a.sets[0].iter().zip(&e.rows) {
        assert_eq!((r.ap_r40, r.ap_r11), (row.ap_r40, row.ap_r11));
        assert!(r.ap_r40_ci.lo <= r.ap_r40 && r.ap_r40 <= r.ap_r40_ci.hi, "{r:?}");
        assert!(r.ap_r40_ci.std > 0.0, "{r:?}");
    }
}

#[test]
fn degenerate_where_every_resample_agrees() {
    let frames = perfect(&kitti_like(30, 4, 0, 5));
    let p = PreparedFrames::new(&frames, true);
    let b = bootstrap(&[&p], None, &config(), &spec(50)).unwrap();
    let row = b.get(0, "Car", Metric::Box3d, Difficulty::All).unwrap();
    assert_eq!((row.ap_r40, row.ap_r40_ci.lo, row.ap_r40_ci.hi, row.ap_r40_ci.std), (100.0, 100.0, 100.0, 0.0));
    // A set against itself: every paired difference is exactly 0.
    let d = bootstrap(&[&p, &p], None, &config(), &spec(50)).unwrap();
    for r in &d.differences[0] {
        assert_eq!((r.ap_r40, r.ap_r40_ci.lo, r.ap_r40_ci.hi), (0.0, 0.0, 0.0), "{r:?}");
    }
}

#[test]
fn more_frames_narrower_intervals() {
    let width = |n: usize| {
        let frames = kitti_like(n, 4, 12, 11);
        let p = PreparedFrames::new(&frames, true);
        let b = bootstrap(&[&p], None, &config(), &spec(300)).unwrap();
        let r = b.get(0, "Car", Metric::Box3d, Difficulty::All).unwrap();
        r.ap_r40_ci.hi - r.ap_r40_ci.lo
    };
    let (small, large) = (width(40), width(360));
    // 1 / sqrt(9) = 1/3 in theory; allow twice that.
    assert!(large < small * 0.67, "40 frames: {small:.2}, 360 frames: {large:.2}");
}

#[test]
fn the_paired_difference_sees_what_the_two_intervals_do_not() {
    let frames = kitti_like(80, 4, 12, 21);
    let worse = degraded(&frames);
    let (a, b) = (PreparedFrames::new(&frames, true), PreparedFrames::new(&worse, true));
    let boot = bootstrap(&[&a, &b], None, &config(), &spec(300)).unwrap();
    let key = ("Car", Metric::Bev, Difficulty::All);
    let (ra, rb) = (boot.get(0, key.0, key.1, key.2).unwrap(), boot.get(1, key.0, key.1, key.2).unwrap());
    let d = boot.difference(1, key.0, key.1, key.2).unwrap();
    assert!((d.ap_r40 - (rb.ap_r40 - ra.ap_r40)).abs() < 1e-12);
    assert!(d.ap_r40 < 0.0, "dropping detections costs AP: {d:?}");
    assert!(d.ap_r40_ci.excludes(0.0), "the paired interval excludes 0: {d:?}");
    // The paired spread is smaller than either set's own.
    assert!(d.ap_r40_ci.std < ra.ap_r40_ci.std.min(rb.ap_r40_ci.std), "{d:?} {ra:?} {rb:?}");
}

#[test]
fn refuses_what_it_cannot_resample() {
    let frames = kitti_like(10, 4, 12, 1);
    let other = kitti_like(10, 4, 12, 2);
    let (p, q) = (PreparedFrames::new(&frames, true), PreparedFrames::new(&other, true));
    let msg = |r: Result<_, vfield_eval::EvalError>| {
        r.map(|_: vfield_eval::bootstrap::Bootstrap| ()).unwrap_err().to_string()
    };
    assert!(msg(bootstrap(&[&p, &q], None, &config(), &spec(10))).contains("not of the frames of set 0"));
    assert!(msg(bootstrap(&[&p], None, &config(), &spec(1))).contains("at least 2"));
    let bad = BootstrapSpec { confidence: 1.0, ..spec(10) };
    assert!(msg(bootstrap(&[&p], None, &config(), &bad)).contains("not in (0, 1)"));
    assert!(msg(bootstrap(&[], None, &config(), &spec(10))).contains("no prediction set"));
    assert!(msg(bootstrap(&[&p], Some(&[]), &config(), &spec(10))).contains("no frame"));
    // A subset resamples its own frames only.
    let b = bootstrap(&[&p], Some(&[0, 1, 2]), &config(), &spec(10)).unwrap();
    assert_eq!(b.frames, 3);
}

/// Twin scenes: frame i and frame n + i are one scene, clean and damaged (here: the damaged frames' detector
/// output has every third detection dropped). The paired interval of crash minus clean excludes 0.
#[test]
fn twins_resample_scenes_with_both_frames() {
    let clean = kitti_like(60, 4, 12, 31);
    let mut frames = clean.clone();
    frames.extend(degraded(&clean).into_iter().map(|mut f| {
        f.id = format!("d{}", f.id);
        f
    }));
    let p = PreparedFrames::new(&frames, true);
    let pairs: Vec<(usize, usize)> = (0..60).map(|i| (i, 60 + i)).collect();
    let b = vfield_eval::bootstrap::bootstrap_twins(&p, &pairs, &config(), &spec(200)).unwrap();
    assert_eq!((b.frames, b.sets.len(), b.differences.len()), (60, 2, 1));
    let key = ("Car", Metric::Bev, Difficulty::All);
    let d = b.difference(1, key.0, key.1, key.2).unwrap();
    let (c, x) = (b.get(0, key.0, key.1, key.2).unwrap(), b.get(1, key.0, key.1, key.2).unwrap());
    assert!((d.ap_r40 - (x.ap_r40 - c.ap_r40)).abs() < 1e-12);
    assert!(d.ap_r40 < 0.0 && d.ap_r40_ci.excludes(0.0), "{d:?}");
    // The clean side alone is the plain bootstrap of the clean frames.
    let alone = bootstrap(&[&p], Some(&(0..60).collect::<Vec<_>>()), &config(), &spec(200)).unwrap();
    assert_eq!(alone.sets[0], b.sets[0]);
    assert!(vfield_eval::bootstrap::bootstrap_twins(&p, &[], &config(), &spec(10)).is_err());
    assert!(vfield_eval::bootstrap::bootstrap_twins(&p, &[(0, 120)], &config(), &spec(10)).is_err());
}

/// A set whose predictions carry no orientation has no AOS row; its differences pair the rows both sets have,
/// by run and metric, not by position.
#[test]
fn differences_pair_rows_by_metric_not_position() {
    let frames = kitti_like(40, 4, 12, 41);
    let mut blind = frames.clone();
    for f in &mut blind {
        for d in &mut f.dt {
            d.alpha = -10.0;
        }
    }
    let cfg = EvalConfig {
        classes: vec![ClassSpec::kitti("Car")],
        metrics: vec![Metric::Bbox2d, Metric::Aos, Metric::Box3d],
        difficulties: vec![Difficulty::Moderate],
    };
    let (a, b) = (PreparedFrames::new(&frames, true), PreparedFrames::new(&blind, true));
    let boot = bootstrap(&[&a, &b], None, &cfg, &spec(50)).unwrap();
    let metrics = |rows: &[vfield_eval::bootstrap::RowInterval]| rows.iter().map(|r| r.metric).collect::<Vec<_>>();
    assert_eq!(metrics(&boot.sets[0]), [Metric::Bbox2d, Metric::Aos, Metric::Box3d]);
    assert_eq!(metrics(&boot.sets[1]), [Metric::Bbox2d, Metric::Box3d]);
    assert_eq!(metrics(&boot.differences[0]), [Metric::Bbox2d, Metric::Box3d]);
    // The same detections otherwise: every paired difference is exactly 0.
    for r in &boot.differences[0] {
        assert_eq!((r.ap_r40, r.ap_r40_ci.lo, r.ap_r40_ci.hi), (0.0, 0.0, 0.0), "{r:?}");
    }
}

/// The mean of paired differences over pairs of detectors (seeds): one pair is the plain paired difference, a
/// pair of a set with itself is exactly 0, the mean of two pairs is the mean of their differences with a spread no
/// larger than theirs on average, and groups resample their own frames.
#[test]
fn pairs_average_paired_differences_over_seeds() {
    use vfield_eval::bootstrap::{bootstrap_pairs, bootstrap_pairs_groups};
    let frames = kitti_like(60, 4, 12, 51);
    let worse = degraded(&frames);
    let much_worse = degraded(&worse);
    let (a, b, c) =
        (PreparedFrames::new(&frames, true), PreparedFrames::new(&worse, true), PreparedFrames::new(&much_worse, true));
    let key = ("Car", Metric::Box3d, Difficulty::All);
    let one = bootstrap_pairs(&[(&a, &b)], None, &config(), &spec(200)).unwrap();
    let plain = bootstrap(&[&a, &b], None, &config(), &spec(200)).unwrap();
    assert_eq!((one.pairs, one.frames, one.rows.len()), (1, 60, plain.differences[0].len()));
    for (p, d) in one.rows.iter().zip(&plain.differences[0]) {
        assert_eq!((p.ap_r40, p.ap_r40_ci, p.ap_r11, p.ap_r11_ci), (d.ap_r40, d.ap_r40_ci, d.ap_r11, d.ap_r11_ci));
    }
    let zero = bootstrap_pairs(&[(&a, &a), (&b, &b)], None, &config(), &spec(50)).unwrap();
    for r in &zero.rows {
        assert_eq!((r.ap_r40, r.ap_r40_ci.lo, r.ap_r40_ci.hi, r.ap_r40_ci.std), (0.0, 0.0, 0.0, 0.0), "{r:?}");
    }
    let two = bootstrap_pairs(&[(&a, &b), (&a, &c)], None, &config(), &spec(200)).unwrap();
    let other = bootstrap_pairs(&[(&a, &c)], None, &config(), &spec(200)).unwrap();
    let (m, x, y) = (
        two.get(key.0, key.1, key.2).unwrap(),
        one.get(key.0, key.1, key.2).unwrap(),
        other.get(key.0, key.1, key.2).unwrap(),
    );
    assert!((m.ap_r40 - 0.5 * (x.ap_r40 + y.ap_r40)).abs() < 1e-9, "{m:?} {x:?} {y:?}");
    assert!(m.ap_r40 < 0.0 && m.ap_r40_ci.excludes(0.0), "{m:?}");
    assert!(m.ap_r40_ci.std <= 0.5 * (x.ap_r40_ci.std + y.ap_r40_ci.std) + 1e-9, "{m:?} {x:?} {y:?}");
    // A pair's order matters: (b, a) is minus (a, b).
    let back = bootstrap_pairs(&[(&b, &a)], None, &config(), &spec(200)).unwrap();
    let r = back.get(key.0, key.1, key.2).unwrap();
    assert!((r.ap_r40 + x.ap_r40).abs() < 1e-12 && (r.ap_r40_ci.lo + x.ap_r40_ci.hi).abs() < 1e-9, "{r:?} {x:?}");
    // Groups: each resamples its own frames; the frames of group "half" alone give the same figures.
    let tag = |fs: &[EvalFrame]| -> Vec<EvalFrame> {
        fs.iter()
            .enumerate()
            .map(|(k, f)| {
                let mut f = f.clone();
                f.groups = if k < 30 { vec!["half".into()] } else { vec![] };
                f
            })
            .collect()
    };
    let (ga, gb) = (tag(&frames), tag(&worse));
    let (pa, pb) = (PreparedFrames::new(&ga, true), PreparedFrames::new(&gb, true));
    let groups = bootstrap_pairs_groups(&[(&pa, &pb)], &config(), &spec(100)).unwrap();
    let subset: Vec<usize> = (0..30).collect();
    assert_eq!(groups.keys().collect::<Vec<_>>(), ["half"]);
    assert_eq!(groups["half"], bootstrap_pairs(&[(&pa, &pb)], Some(&subset), &config(), &spec(100)).unwrap());
    assert_eq!(groups["half"].frames, 30);
    // What it refuses: no pair, a pair of other frames.
    let q = kitti_like(60, 4, 12, 52);
    let q = PreparedFrames::new(&q, true);
    assert!(bootstrap_pairs(&[], None, &config(), &spec(10)).unwrap_err().to_string().contains("no pair"));
    let err = bootstrap_pairs(&[(&a, &b), (&a, &q)], None, &config(), &spec(10)).unwrap_err().to_string();
    assert!(err.contains("not of the frames of set 0"), "{err}");
}
