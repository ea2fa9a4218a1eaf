//! End-to-end test of `vfield train` and `vfield predict` through the built binary on a few simulator frames:
//! run directory contents, resumption of a finished run, KITTI result files with scores.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] functions

mod common;

use common::{tiny_config, vfield};

#[test]
fn train_then_predict_on_simulated_frames() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let run = tmp.path().join("run");
    let pred = tmp.path().join("pred");
    vfield(&["sim", "kitti", "--frames", "4", "--seed", "3", "--out", data.to_str().unwrap()]);
    // The tiny profile, two epochs, trained on the train split and validated on the val split.
    let cfg = tiny_config(tmp.path(), 2);
    let train = || {
        vfield(&[
            "train",
            "--config",
            cfg.to_str().unwrap(),
            "--data",
            data.to_str().unwrap(),
            "--out",
            run.to_str().unwrap(),
            "--quiet",
        ])
    };
    let out = train();
    assert!(out.contains("epoch   2"), "{out}");
    for f in ["config.toml", "model.bpk", "metrics.json", "state.json"] {
        assert!(run.join(f).exists(), "{f}");
    }
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(metrics.as_array().unwrap().len(), 2);
    assert!(metrics[1]["val"]["Car/3d/moderate/R40"].is_number(), "{metrics}");
    // Rerunning a finished run resumes at its end and trains nothing more.
    let again = train();
    assert!(again.contains("resuming after epoch 2"), "{again}");

    let out = vfield(&[
        "predict",
        "--run",
        run.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
        "--out",
        pred.to_str().unwrap(),
    ]);
    assert!(out.contains("4 frames"), "{out}");
    let files: Vec<_> = std::fs::read_dir(&pred).unwrap().collect();
    assert_eq!(files.len(), 4);
    // Every line is a 16-column KITTI result line.
    for f in files {
        let text = std::fs::read_to_string(f.unwrap().path()).unwrap();
        for line in text.lines() {
            assert_eq!(line.split_whitespace().count(), 16, "{line}");
        }
    }
}
