//! The fast CI learning test (issue point 6): the tiny profile overfits a few synthetic frames on burn-flex; the
//! loss falls at least 10x and the training frames' BEV AP@0.5 (R40) exceeds 90.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] functions

mod common;

use vfield_detect::Config;
use vfield_detect::data::LabelledFrame;
use vfield_detect::run::evaluate::{evaluate, predict_frames};
use vfield_detect::run::train::{NoProgress, TrainOptions, train};

#[test]
fn tiny_pointpillars_overfits_eight_frames() {
    let mut cfg = Config::builtin("tiny").unwrap();
    cfg.train.epochs = 40;
    cfg.train.batch_size = 4;
    cfg.train.val_every = 0;
    // 48 cars: the devkit's R40 advances recall by at most 1/40 per threshold, so fewer than 40 ground-truth
    // objects cap the AP below 100 even for perfect detections (12 cars cap it at 27.5).
    let samples: Vec<_> = (0..8).map(|i| common::scene(&format!("{i:06}"), 6, 100 + i)).collect();
    let frames: Vec<LabelledFrame> = samples
        .iter()
        .map(|s| LabelledFrame { sample: s.clone(), objects: Vec::new(), calib: None, image_size: None })
        .collect();
    let run = tempfile::tempdir().unwrap();
    let t = std::time::Instant::now();
    let report = train(&cfg, &samples, &[], run.path(), &TrainOptions::flex(), &mut NoProgress).unwrap();
    let secs = t.elapsed().as_secs_f64();
    let first = report.history.first().unwrap().loss;
    let last = report.history.last().unwrap().loss;
    println!(
        "trained {} epochs in {secs:.1} s: loss {first:.4} -> {last:.4} ({:.1}x)",
        report.history.len(),
        first / last
    );
    for m in &report.history {
        println!(
            "epoch {:3}  loss {:.4}  cls {:.4}  loc {:.4}  dir {:.4}  lr {:.5}",
            m.epoch, m.loss, m.loss_cls, m.loss_loc, m.loss_dir, m.lr
        );
    }
    assert!(first / last >= 10.0, "loss fell only {:.2}x", first / last);

    let dets = predict_frames(&report.model, &frames, 2).unwrap();
    for (f, d) in frames.iter().zip(&dets) {
        println!("frame {}: {} cars, {} detections", f.sample.id, f.sample.boxes.len(), d.len());
    }
    let e = evaluate(&frames, &dets, &cfg.model.class_names(), Some(0.5)).unwrap();
    let bev = e.get("Car", vfield_eval::Metric::Bev, vfield_eval::Difficulty::All).unwrap().ap_r40;
    let ap3d = e.get("Car", vfield_eval::Metric::Box3d, vfield_eval::Difficulty::All).unwrap().ap_r40;
    println!("training frames: BEV AP@0.5 R40 {bev:.2}, 3D AP@0.5 R40 {ap3d:.2}");
    assert!(bev > 90.0, "BEV AP {bev}");

    // The run directory holds weights, metrics and the resolved config.
    for f in ["config.toml", "model.bpk", "metrics.json", "state.json"] {
        assert!(run.path().join(f).exists(), "{f}");
    }
    let saved = Config::load(&run.path().join("config.toml")).unwrap();
    assert_eq!(saved, cfg);
}
