//! The baselines of Table 1 on the tiny profile (synthetic scenes, no data on disk): each attack lowers the
//! detector's `L_adv` on the attacked objects; L2 keeps every displacement within eps and Chamfer the object's
//! Chamfer distance; removal removes exactly the stated share of each object's points; generation adds exactly
//! that share, inside the box; cached examples are reused on a second preparation, recomputed when the
//! detector's weights or the frame change, and swapped in by the pipeline step.
#![allow(clippy::unwrap_used, clippy::expect_used)]

#[path = "../../vfield-detect/tests/common/mod.rs"]
mod common;

use burn::prelude::*;
use vfield_core::adversarial::{CacheSpec, CachedAdversarial, prepare};
use vfield_core::baselines::{AttackedFrame, Budget, Method, attack_samples, share_count};
use vfield_detect::augment::SceneAugment;
use vfield_detect::{Config as DetectConfig, Frozen, PointPillars, Sample};
use vfield_geom::rng::SplitMix64;

/// The tiny profile, untrained (seeded): its proposals all score about 0.01, so the budget counts every
/// proposal (`min_score = 0`).
fn detector(seed: u64) -> Frozen<PointPillars> {
    let cfg = DetectConfig::builtin("tiny").unwrap();
    Frozen::new(PointPillars::seeded(&cfg.model, &Device::flex().autodiff(), seed).unwrap())
}

fn budget() -> Budget {
    Budget { iterations: 25, lr: 0.01, init_std: 0.0, min_score: 0.0, batch_size: 2, ..Budget::default() }
}

fn frames() -> Vec<Sample> {
    (0..2).map(|i| common::scene(&format!("{i:06}"), 2, 70 + i)).collect()
}

fn xyz(p: &[f32; 4]) -> [f32; 3] {
    [p[0], p[1], p[2]]
}

fn attack(method: Method, samples: &[Sample]) -> Vec<AttackedFrame> {
    let refs: Vec<&Sample> = samples.iter().collect();
    let mut calls = 0;
    let out = attack_samples(&detector(1), &refs, 0, method, &budget(), &mut |_, _| calls += 1).unwrap();
    assert_eq!(calls, 1, "one batch of two frames");
    out
}

#[test]
fn every_attack_lowers_the_loss_within_its_budget() {
    let samples = frames();
    for method in Method::ALL {
        let out = attack(method, &samples);
        assert_eq!(out.len(), 2);
        let f = &out[0];
        assert!(
            f.batch_loss_attacked < f.batch_loss_clean,
            "{method:?}: {} -> {}",
            f.batch_loss_clean,
            f.batch_loss_attacked
        );
        for (s, a) in samples.iter().zip(&out) {
            assert_eq!(a.objects.len(), s.boxes.len(), "{method:?}: every car is attacked");
            for o in &a.objects {
                let n = o.indices.len();
                let k = share_count(n, 0.1);
                let clean: Vec<[f32; 4]> = o.indices.iter().map(|&i| s.points[i as usize]).collect();
                match method {
                    Method::L2 => {
                        assert_eq!(o.points.len(), n);
                        for (p, q) in o.points.iter().zip(&clean) {
                            let d = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
                            assert!(d <= 0.3 + 1e-5, "{d}");
                            assert_eq!(p[3], q[3], "intensity kept");
                        }
                        assert!(o.points != clean, "L2 moved nothing");
                    }
                    Method::Chamfer => {
                        assert_eq!(o.points.len(), n);
                        let x: Vec<[f32; 3]> = o.points.iter().map(xyz).collect();
                        let y: Vec<[f32; 3]> = clean.iter().map(xyz).collect();
                        assert!(vfield_geom::chamfer_one_way(&x, &y) <= 0.3 + 1e-4);
                    }
                    Method::Removal => {
                        assert!(k > 0);
                        assert_eq!(o.points.len(), n - k, "removal removes round(10 %) of {n}");
                        // What is left is a subset of the clean points, unmoved.
                        assert!(o.points.iter().all(|p| clean.contains(p)));
                    }
                    Method::Generation => {
                        assert_eq!(o.points.len(), n + k, "generation adds round(10 %) of {n}");
                        assert_eq!(o.points[..n], clean[..], "the object's own points stay");
                        let b = s.boxes[o.object];
                        for p in &o.points[n..] {
                            let q = nalgebra::Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
                            assert!(b.contains(&q, 1e-6), "added point {p:?} outside its box");
                        }
                    }
                }
            }
        }
        // Same inputs, same bytes.
        assert_eq!(attack(method, &samples), out, "{method:?} is deterministic");
    }
}

#[test]
fn cached_examples_are_reused_and_invalidated() {
    let samples = frames();
    let refs: Vec<&Sample> = samples.iter().collect();
    let root = tempfile::tempdir().unwrap();
    let spec =
        CacheSpec { method: Method::L2, budget: budget(), class: "Car".into(), detector_sha256: "weights-a".into() };
    let (first, _) = prepare(&detector(1), &refs, 0, &spec, root.path(), &mut |_, _| {}).unwrap();
    assert_eq!((first.computed, first.reused), (2, 0));
    assert_eq!(first.objects, 4);
    // A second epoch (or a resumed run) prepares again: nothing is recomputed.
    let (again, _) = prepare(&detector(1), &refs, 0, &spec, root.path(), &mut |_, _| {}).unwrap();
    assert_eq!((again.computed, again.reused), (0, 2));
    assert_eq!(again.folder, first.folder);
    // Other weights: another folder, everything computed again.
    let other = CacheSpec { detector_sha256: "weights-b".into(), ..spec.clone() };
    let (b, _) = prepare(&detector(2), &refs, 0, &other, root.path(), &mut |_, _| {}).unwrap();
    assert_ne!(b.folder, first.folder);
    assert_eq!(b.computed, 2);
    // Another budget too.
    let longer = CacheSpec { budget: Budget { iterations: 9, ..budget() }, ..spec.clone() };
    assert_ne!(longer.folder(root.path()), first.folder);
    // A frame that changed is recomputed, the other reused.
    let mut changed = samples.clone();
    changed[1].points[0][0] += 0.5;
    let crefs: Vec<&Sample> = changed.iter().collect();
    let (c, _) = prepare(&detector(1), &crefs, 0, &spec, root.path(), &mut |_, _| {}).unwrap();
    assert_eq!((c.computed, c.reused), (1, 1));

    // The step swaps one attacked object per scene for its example, deterministically with the pipeline seed.
    let refs: Vec<&Sample> = samples.iter().collect();
    let (_, prepared) = prepare(&detector(1), &refs, 0, &spec, root.path(), &mut |_, _| {}).unwrap();
    let step = CachedAdversarial::open(root.path(), &spec, &refs, None).unwrap();
    // What prepare hands back is what the cache holds.
    for s in &samples {
        assert_eq!(prepared.frame(&s.id), step.frame(&s.id));
    }
    let apply = |seed: u64| {
        let mut s = samples[0].clone();
        step.apply(&mut s, &mut SplitMix64::new(seed)).unwrap();
        s
    };
    let (x, y) = (apply(3), apply(3));
    assert_eq!(x, y);
    let example = step.frame(&samples[0].id).unwrap();
    let changed_points: Vec<usize> = (0..x.points.len()).filter(|&i| x.points[i] != samples[0].points[i]).collect();
    assert!(!changed_points.is_empty());
    // Only the points of one object changed.
    let owner = example.objects.iter().find(|o| o.indices.contains(&(changed_points[0] as u32))).unwrap();
    assert!(changed_points.iter().all(|&i| owner.indices.contains(&(i as u32))));
    // A frame the cache does not know, or a frame changed before the step, is an error, not a silent no-op.
    let mut unknown = samples[0].clone();
    unknown.id = "999999".into();
    assert!(step.apply(&mut unknown, &mut SplitMix64::new(0)).is_err());
    let mut moved = samples[0].clone();
    moved.points.pop();
    let err = step.apply(&mut moved, &mut SplitMix64::new(0)).unwrap_err().to_string();
    assert!(err.contains("must come first"), "{err}");
    // Opening a cache that lacks a frame names it.
    let missing = CacheSpec { detector_sha256: "never-prepared".into(), ..spec };
    let err = CachedAdversarial::open(root.path(), &missing, &refs, None).unwrap_err().to_string();
    assert!(err.contains("prepare the cache first"), "{err}");
}

/// The examples of `method` prepared in `root`, in frame order, with what the preparation reported.
fn prepared_in(
    root: &std::path::Path,
    method: Method,
    samples: &[Sample],
) -> (vfield_core::adversarial::PrepareReport, Vec<AttackedFrame>) {
    let refs: Vec<&Sample> = samples.iter().collect();
    let spec = CacheSpec { method, budget: budget(), class: "Car".into(), detector_sha256: "weights-a".into() };
    let (report, examples) = prepare(&detector(1), &refs, 0, &spec, root, &mut |_, _| {}).unwrap();
    let frames = samples.iter().map(|s| examples.frame(&s.id).unwrap().clone()).collect();
    (report, frames)
}

#[test]
fn l2_removal_and_generation_share_their_first_optimisation_with_the_same_bytes() {
    let samples = frames();
    // Each attack alone, in a cache of its own.
    let alone: Vec<Vec<AttackedFrame>> = [Method::Removal, Method::L2, Method::Generation]
        .into_iter()
        .map(|m| {
            let root = tempfile::tempdir().unwrap();
            let (report, frames) = prepared_in(root.path(), m, &samples);
            assert_eq!((report.computed, report.stages_reused), (2, 0), "{m:?}");
            assert_eq!(report.stage_seconds, 0.0);
            frames
        })
        .collect();
    // In one cache: removal computes the stage of the batch, L2 and generation start from it.
    let shared = tempfile::tempdir().unwrap();
    let (first, removal) = prepared_in(shared.path(), Method::Removal, &samples);
    assert_eq!(first.stages_reused, 0);
    assert_eq!(removal, alone[0]);
    let stage_dir = CacheSpec {
        method: Method::Removal,
        budget: budget(),
        class: "Car".into(),
        detector_sha256: "weights-a".into(),
    }
    .stage_folder(shared.path())
    .unwrap();
    assert_eq!(std::fs::read_dir(&stage_dir).unwrap().count(), 1, "one batch, one stage");
    for (i, m) in [(1, Method::L2), (2, Method::Generation)] {
        let (report, frames) = prepared_in(shared.path(), m, &samples);
        assert_eq!((report.computed, report.stages_reused), (2, 1), "{m:?} starts from the kept stage");
        // The reused stage's cost is counted: at least the 25 steps' forward and backward passes took some time.
        assert!(report.stage_seconds > 0.0, "{m:?}");
        assert_eq!(frames, alone[i], "{m:?}: the same bytes as alone");
    }
    // Chamfer's optimisation is its own: no stage.
    let chamfer =
        CacheSpec { method: Method::Chamfer, budget: budget(), class: "Car".into(), detector_sha256: "w".into() };
    assert!(chamfer.stage_folder(shared.path()).is_none());
    // Another batch (a frame changed, so it is attacked alone) does not take the stage of the first.
    let mut changed = samples.clone();
    changed[1].points[0][0] += 0.5;
    let (report, _) = prepared_in(shared.path(), Method::L2, &changed);
    assert_eq!((report.computed, report.reused, report.stages_reused), (1, 1, 0));
    // Another detector's stages live elsewhere.
    let other =
        CacheSpec { method: Method::L2, budget: budget(), class: "Car".into(), detector_sha256: "weights-b".into() };
    assert_ne!(other.stage_folder(shared.path()).unwrap(), stage_dir);
}
