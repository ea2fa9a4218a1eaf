//! End-to-end test of `vfield train` and `vfield predict` through the built binary on a few simulator frames:
//! run directory contents, resumption of a finished run, KITTI result files with scores.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] functions

mod common;

use common::{fails, tiny_config, vfield};

#[test]
fn train_then_predict_on_simulated_frames() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let run = tmp.path().join("run");
    let pred = tmp.path().join("pred");
    vfield(&["sim", "kitti", "--frames", "4", "--seed", "3", "--out", data.to_str().unwrap()]);
    // The tiny profile, two epochs, trained on the train split and validated on the val split.
    let cfg = tiny_config(tmp.path(), 2);
    let args = |extra: &[&'static str]| -> Vec<String> {
        let base = ["train", "--config", cfg.to_str().unwrap(), "--data", data.to_str().unwrap()];
        base.into_iter()
            .chain(["--out", run.to_str().unwrap(), "--quiet"])
            .chain(extra.iter().copied())
            .map(String::from)
            .collect()
    };
    let train = |extra: &[&'static str]| vfield(&args(extra).iter().map(String::as_str).collect::<Vec<_>>());
    let out = train(&[]);
    assert!(out.contains("epoch   2"), "{out}");
    for f in ["config.toml", "model.bpk", "metrics.json", "state.json"] {
        assert!(run.join(f).exists(), "{f}");
    }
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(metrics.as_array().unwrap().len(), 2);
    assert!(metrics[1]["val"]["Car/3d/moderate/R40"].is_number(), "{metrics}");
    // Rerunning into a run directory without --resume is refused, the top line saying why and what to do.
    let e = fails(&args(&[]).iter().map(String::as_str).collect::<Vec<_>>());
    let top = e.lines().find(|l| l.starts_with("error: ")).unwrap_or_default();
    assert!(top.contains("holds a run (2 of 2 epochs done)"), "{e}");
    assert!(e.contains("hint: pass --resume"), "{e}");
    // With --resume a finished run resumes at its end, trains nothing more and rewrites nothing.
    let weights = std::fs::read(run.join("model.bpk")).unwrap();
    let again = train(&["--resume"]);
    assert!(again.contains("resuming after epoch 2"), "{again}");
    assert!(std::fs::read(run.join("model.bpk")).unwrap() == weights);
    // A changed config value other than the epochs is refused; --epochs 3 extends the finished run by one epoch.
    let e = fails(&args(&["--resume", "--set", "train.lr_max=0.5"]).iter().map(String::as_str).collect::<Vec<_>>());
    assert!(e.contains("different configuration"), "{e}");
    let longer = train(&["--resume", "--epochs", "3"]);
    assert!(longer.contains("epoch   3/3"), "{longer}");
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(metrics.as_array().unwrap().len(), 3);
    // --set, --batch-size and --epochs land in the run's resolved config; an unknown key is an error.
    let other = tmp.path().join("run_set");
    let o = other.to_str().unwrap();
    let d = data.to_str().unwrap();
    let c = cfg.to_str().unwrap();
    let set = ["train", "--config", c, "--data", d, "--out", o, "--quiet", "--epochs", "1", "--batch-size", "1"];
    vfield(&[&set[..], &["--set", "train.lr_max=0.002", "--set", "post.score_threshold=0.2"]].concat());
    let saved = vfield_detect::Config::load(&other.join("config.toml")).unwrap();
    assert_eq!((saved.train.epochs, saved.train.batch_size, saved.train.lr_max), (1, 1, 0.002));
    assert_eq!(saved.post.score_threshold, 0.2);
    let e = fails(&["train", "--config", c, "--data", d, "--out", o, "--set", "train.lr_mx=1"]);
    let top = e.lines().find(|l| l.starts_with("error: ")).unwrap_or_default();
    assert!(top.contains("no key `lr_mx` in `train`"), "{e}");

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
