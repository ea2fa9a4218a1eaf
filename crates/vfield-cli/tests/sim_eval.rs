//! The simulator end to end: `vfield sim` -> disk -> crashd-io readers -> vfield-eval with the ground truth as
//! predictions gives AP 100 (where the devkit's sampling allows it: more than 40 objects) in the KITTI and CrashD
//! layouts.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] functions

use std::path::Path;
use std::process::Command;

use crashd_io::crashd::{CrashdDir, CrashdOptions};
use crashd_io::{FrameSource, Object};
use vfield_eval::dataset::{TwoD, load_kitti_dirs};
use vfield_eval::{ClassSpec, Difficulty, EvalConfig, EvalFrame, EvalObject, Metric, evaluate};

fn sim(kind: &str, extra: &[&str], out: &Path) {
    let st = Command::new(env!("CARGO_BIN_EXE_vfield"))
        .args(["sim", kind, "--profile", "smoke", "--seed", "4", "--quiet", "--out"])
        .arg(out)
        .args(extra)
        .status()
        .unwrap();
    assert!(st.success(), "vfield sim {kind} failed");
}

/// Copies every label file to `pred` with a score column (DontCare dropped): perfect predictions.
fn predictions_from_gt(label_dir: &Path, pred: &Path) -> usize {
    std::fs::create_dir_all(pred).unwrap();
    let mut n = 0;
    for e in std::fs::read_dir(label_dir).unwrap() {
        let p = e.unwrap().path();
        let objs: Vec<Object> = crashd_io::read_label_file(&p)
            .unwrap()
            .into_iter()
            .filter(|o| o.class_name != "DontCare")
            .enumerate()
            .map(|(k, o)| Object { score: Some(0.99 - 0.01 * k as f64), ..o })
            .collect();
        n += objs.len();
        crashd_io::write_label_file(&pred.join(p.file_name().unwrap()), &objs).unwrap();
    }
    n
}

/// What perfect predictions score under the devkit's threshold sampling: 100 with more than 40 ground-truth
/// objects; with `n <= 40` it samples only `n` thresholds, so R40 is `(n - 1) / 40` and R11 `ceil(n / 4) / 11`.
fn perfect_ap(n: usize) -> (f64, f64) {
    if n > 40 { (100.0, 100.0) } else { (100.0 * (n - 1) as f64 / 40.0, 100.0 * n.div_ceil(4) as f64 / 11.0) }
}

fn assert_perfect(frames: &[EvalFrame], config: &EvalConfig, what: &str) {
    let ev = evaluate(frames, config).unwrap();
    let mut full_rows = 0;
    for r in &ev.rows {
        if r.num_gt == 0 {
            continue;
        }
        let (r40, r11) = perfect_ap(r.num_gt);
        full_rows += usize::from(r.num_gt > 40);
        assert!(
            (r.ap_r40 - r40).abs() < 1e-9 && (r.ap_r11 - r11).abs() < 1e-9,
            "{what}: {} {:?} {:?} AP R40 {} R11 {} with {} gt (perfect: {r40} / {r11})",
            r.class,
            r.metric,
            r.difficulty,
            r.ap_r40,
            r.ap_r11,
            r.num_gt
        );
    }
    assert!(full_rows > 0, "{what}: no row had more than 40 ground-truth objects, so none could reach AP 100");
}

#[test]
fn simulated_kitti_and_crashd_give_ap_100_with_gt_as_predictions() {
    let tmp = tempfile::tempdir().unwrap();
    let classes = || vec![ClassSpec::kitti("Car"), ClassSpec::kitti("Pedestrian"), ClassSpec::kitti("Cyclist")];

    // KITTI layout, with 2D boxes and the KITTI difficulties.
    let kitti = tmp.path().join("kitti");
    // 10 frames rather than the smoke profile's 4, so that some rows hold more than 40 cars.
    sim("kitti", &["--frames", "10"], &kitti);
    let labels = kitti.join("training/label_2");
    assert!(predictions_from_gt(&labels, &tmp.path().join("pred_k")) > 0);
    let loaded = load_kitti_dirs(&labels, &tmp.path().join("pred_k"), None, TwoD::Auto).unwrap();
    assert!(loaded.with_2d && loaded.missing_predictions.is_empty());
    assert_perfect(&loaded.frames, &EvalConfig::kitti(classes()), "kitti");

    // CrashD in the KITTI layout: 2D where the car is in the image, and without 2D over every car.
    let crashd = tmp.path().join("crashd");
    sim("crashd", &[], &crashd);
    let labels = crashd.join("kitti/training/label_2");
    assert!(predictions_from_gt(&labels, &tmp.path().join("pred_c")) >= 24);
    let loaded = load_kitti_dirs(&labels, &tmp.path().join("pred_c"), None, TwoD::Auto).unwrap();
    // Cars outside the camera image have no 2D box (zeros, truncation 1): 2D and AOS only at the KITTI
    // difficulties, which ignore them; BEV and 3D also over every car.
    let with_2d =
        EvalConfig { difficulties: Difficulty::KITTI.to_vec(), ..EvalConfig::kitti(vec![ClassSpec::kitti("Car")]) };
    assert_perfect(&loaded.frames, &with_2d, "crashd kitti layout, 2D");
    let all =
        EvalConfig { metrics: vec![Metric::Bev, Metric::Box3d], ..EvalConfig::kitti(vec![ClassSpec::kitti("Car")]) };
    assert_perfect(&loaded.frames, &all, "crashd kitti layout, 3D");
    let loaded = load_kitti_dirs(&labels, &tmp.path().join("pred_c"), None, TwoD::No).unwrap();
    assert_perfect(&loaded.frames, &EvalConfig::without_2d(vec![ClassSpec::kitti("Car")]), "crashd without 2D");
    // The CrashD groups from the class-folder splits, with their bootstrap intervals, through the binary.
    let out = Command::new(env!("CARGO_BIN_EXE_vfield"))
        .args(["eval", "--classes", "Car", "--no-2d", "--bootstrap", "20", "--gt"])
        .arg(&labels)
        .arg("--pred")
        .arg(tmp.path().join("pred_c"))
        .arg("--crashd-splits")
        .arg(crashd.join("kitti/ImageSets"))
        .output()
        .unwrap();
    let report = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for group in ["normal/clean", "rare/crash", "rare/tbone/hard/clean", "normal/linear/light/crash"] {
        assert!(report.contains(&format!("| {group} |")), "{group} missing:\n{report}");
    }
    assert!(report.contains("Per group: Car 3d AP R40, visible"), "{report}");
    // The damage effect paired by twin scene, per fine group and per car kind.
    assert!(report.contains("Damage, paired by scene: Car 3d AP R40, visible"), "{report}");
    for group in ["| normal |", "| rare |", "| rare/linear/hard |"] {
        assert!(report.contains(group), "{group} missing:\n{report}");
    }

    // CrashD native layout: all 24 class folders, boxes from the corner arrays and the pickles.
    let native = CrashdDir::open(&crashd.join("crashd"), CrashdOptions::default()).unwrap();
    assert!(native.problems().is_empty(), "{:?}", native.problems());
    assert_eq!(native.folders().len(), 24);
    let frames: Vec<EvalFrame> = (0..native.len())
        .map(|i| {
            let f = native.load(i).unwrap();
            assert!(f.meta.warnings.is_empty(), "{:?}", f.meta.warnings);
            let gt: Vec<EvalObject> =
                f.objects.iter().map(|o| EvalObject::from_lidar_box("Car", o.box3.unwrap(), 0.0)).collect();
            let dt = f.objects.iter().map(|o| EvalObject::from_lidar_box("Car", o.box3.unwrap(), 0.9)).collect();
            let groups = f.meta.crashd.iter().map(|c| c.category.group()).collect();
            EvalFrame { id: format!("{i}"), gt, dt, groups }
        })
        .collect();
    assert!(frames.iter().map(|f| f.gt.len()).sum::<usize>() >= 24);
    assert_perfect(&frames, &EvalConfig::without_2d(vec![ClassSpec::kitti("Car")]), "crashd native");
}

/// `vfield sim waymo`: the Waymo-in-KITTI-format layout crashd-io's Waymo reader opens, read through the
/// transfer transform a KITTI-trained detector needs, scored with the paper's Waymo protocol (IoU 0.5, the
/// out-of-domain `visible` difficulty): the ground truth as predictions is perfect.
#[test]
fn simulated_waymo_reads_through_the_transfer_transform() {
    use crashd_io::waymo::{TransferTransform, WaymoDir, WaymoOptions};
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("waymo");
    // 24 frames rather than the smoke profile's 4, so that more than 40 cars are in the crop.
    sim("waymo", &["--frames", "24"], &out);
    let manifest = std::fs::read_to_string(out.join("vfield-manifest.json")).unwrap();
    assert!(manifest.contains("vfield sim waymo --frames 24 --seed 4"), "{manifest}");
    let dir =
        WaymoDir::open(&out, WaymoOptions { transfer: Some(TransferTransform::default()), ..WaymoOptions::default() })
            .unwrap();
    assert_eq!(dir.len(), 24);
    let mut cars = 0;
    let frames: Vec<EvalFrame> = (0..dir.len())
        .map(|i| {
            let f = dir.load(i).unwrap();
            let extra = f.meta.extra.as_ref().map(|e| e.width);
            assert_eq!(extra, Some(2), "x y z intensity + elongation and the range-image index");
            let objects: Vec<&Object> =
                f.objects.iter().filter(|o| o.class_name == "Car" && o.box3.is_some()).collect();
            cars += objects.len();
            let lidar = |o: &Object, score: f64| {
                let mut e = EvalObject::from_lidar_box("Car", o.box3.unwrap(), score);
                e.truncation = o.truncation;
                e
            };
            let gt = objects.iter().map(|o| lidar(o, 0.0)).collect();
            let dt = objects.iter().enumerate().map(|(k, o)| lidar(o, 0.99 - 0.001 * k as f64)).collect();
            EvalFrame { id: f.id.clone(), gt, dt, groups: Vec::new() }
        })
        .collect();
    assert!(cars > 0);
    let mut cfg = EvalConfig::without_2d(vec![ClassSpec::kitti("Car")]);
    cfg.classes[0].iou_bev = 0.5;
    cfg.classes[0].iou_3d = 0.5;
    assert_perfect(&frames, &cfg, "waymo through the transfer transform");
}
