//! `vfield convert crashd`: the native layout of a simulated CrashD set, converted, holds what the simulator's own
//! KITTI layout of it holds (the same class folders with the same frame counts, the same cars), and the benchmark's
//! evaluation reads it: the ground truth scored against itself is a perfect detector in every group (no FP, no FN),
//! with the damage effect paired by twin scene.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::collections::BTreeMap;
use std::path::Path;

use common::{fails, vfield};

fn split_sizes(sets: &Path) -> BTreeMap<String, usize> {
    std::fs::read_dir(sets)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "txt"))
        .map(|p| {
            let n = std::fs::read_to_string(&p).unwrap().lines().filter(|l| !l.trim().is_empty()).count();
            (p.file_stem().unwrap().to_string_lossy().into_owned(), n)
        })
        .collect()
}

fn cars(labels: &Path) -> usize {
    std::fs::read_dir(labels)
        .unwrap()
        .map(|e| std::fs::read_to_string(e.unwrap().path()).unwrap().lines().filter(|l| l.starts_with("Car ")).count())
        .sum()
}

#[test]
fn converted_crashd_matches_the_simulators_kitti_layout_and_evaluates() {
    let tmp = tempfile::tempdir().unwrap();
    let sim = tmp.path().join("sim");
    vfield(&["sim", "crashd", "--frames", "6", "--seed", "3", "--out", sim.to_str().unwrap(), "--quiet"]);
    let out = tmp.path().join("conv");
    let log = vfield(&["convert", "crashd", sim.join("crashd").to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(log.contains("12 frames"), "{log}");

    // The same class files with the same sizes (the simulator's crash.txt / clean.txt aside), and every car.
    let mut theirs = split_sizes(&sim.join("kitti/ImageSets"));
    theirs.remove("crash");
    theirs.remove("clean");
    assert_eq!(split_sizes(&out.join("ImageSets")), theirs);
    assert_eq!(cars(&out.join("training/label_2")), cars(&sim.join("kitti/training/label_2")));
    assert_eq!(std::fs::read_to_string(out.join("ids.csv")).unwrap().lines().count(), 13);

    // The ground truth as predictions (a score column added, distinct scores: the devkit's thresholds do not
    // resolve ties): a perfect detector in every group, the twin table present.
    let pred = tmp.path().join("pred");
    std::fs::create_dir_all(&pred).unwrap();
    let mut k = 0u32;
    for e in std::fs::read_dir(out.join("training/label_2")).unwrap() {
        let p = e.unwrap().path();
        let text: String = std::fs::read_to_string(&p)
            .unwrap()
            .lines()
            .map(|l| {
                k += 1;
                format!("{l} {}\n", 0.99 - f64::from(k) * 1e-3)
            })
            .collect();
        std::fs::write(pred.join(p.file_name().unwrap()), text).unwrap();
    }
    let groups = tmp.path().join("groups.json");
    let md = vfield(&[
        "eval",
        "--gt",
        out.join("training/label_2").to_str().unwrap(),
        "--pred",
        pred.to_str().unwrap(),
        "--classes",
        "Car",
        "--no-2d",
        "--difficulties",
        "all",
        "--crashd-splits",
        out.join("ImageSets").to_str().unwrap(),
        "--bootstrap",
        "20",
        "--groups-json",
        groups.to_str().unwrap(),
    ]);
    assert!(md.contains("Damage, paired by scene"), "{md}");
    let g: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&groups).unwrap()).unwrap();
    let g = g.as_object().unwrap();
    assert!(g.contains_key("normal/clean") && g.contains_key("normal/crash"), "{:?}", g.keys().collect::<Vec<_>>());
    for (name, v) in g {
        for m in v["metrics"].as_array().unwrap() {
            // A perfect detector's AP R40 under the devkit: one threshold per true positive, at most 41, and the
            // precision array beyond them zero, so (min(n, 41) - 1) / 40 for n ground-truth cars.
            let n = m["num_gt"].as_u64().unwrap();
            if n > 0 {
                let perfect = 100.0 * (n.min(41) - 1) as f64 / 40.0;
                assert!((m["ap_r40"].as_f64().unwrap() - perfect).abs() < 1e-9, "{name}: {m}");
            }
        }
        let c = &v["counts"][0];
        assert_eq!(c["fp"], 0, "{name}: {c}");
        assert_eq!(c["fn_"], 0, "{name}: {c}");
    }

    // Predicting a whole native root writes one folder of results per class folder (its ids repeat), each
    // holding every frame of its folder.
    let cfg = common::tiny_config(tmp.path(), 1);
    let run = tmp.path().join("run");
    vfield(&[
        "train",
        "--config",
        cfg.to_str().unwrap(),
        "--data",
        out.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
        "--set",
        "data.train_split=\"val\"",
        "--set",
        "data.val_split=\"val\"",
        "--quiet",
    ]);
    let native_pred = tmp.path().join("native_pred");
    vfield(&[
        "predict",
        "--run",
        run.to_str().unwrap(),
        "--data",
        sim.join("crashd").to_str().unwrap(),
        "--out",
        native_pred.to_str().unwrap(),
    ]);
    let per_folder = split_sizes(&out.join("ImageSets"));
    let mut written = 0;
    for (folder, n) in per_folder.iter().filter(|(f, _)| *f != "val") {
        let files = std::fs::read_dir(native_pred.join(folder)).unwrap().count();
        assert_eq!(files, *n, "{folder}");
        written += files;
    }
    assert_eq!(written, 12);

    // A second conversion into the same folder is refused.
    let e = fails(&["convert", "crashd", sim.join("crashd").to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(e.contains("not empty"), "{e}");
}
