//! End-to-end `vfield inspect`: the real sample data (skipped when absent), a CrashD layout written by crashd-io,
//! and a KITTI folder with broken files (non-zero exit naming each of them).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::PathBuf;
use std::process::Command;

fn vfield(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_vfield")).args(args).output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn data_dir() -> Option<PathBuf> {
    crashd_io::sample_data::locate(&crashd_io::sample_data::manifest_dir(env!("CARGO_MANIFEST_DIR")))
}

#[test]
fn inspect_sample_kitti_and_waymo() {
    let Some(d) = data_dir() else { return };
    let kitti = d.join("kitti-sample");
    let (rc, out, err) = vfield(&["inspect", kitti.to_str().unwrap(), "--json"]);
    assert_eq!(rc, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["layout"], "kitti");
    let frames = v["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 6);
    assert_eq!(frames[1]["id"], "000001");
    assert_eq!(frames[1]["points"], 120_268);
    assert_eq!(frames[1]["objects"]["Car"], 1);
    assert_eq!(v["problems"].as_array().unwrap().len(), 0);
    let (rc, text, _) = vfield(&["inspect", kitti.to_str().unwrap()]);
    assert_eq!(rc, 0);
    assert!(
        text.contains("layout: kitti") && text.contains("points per frame: min 113110 / median 115976 / max 126891"),
        "{text}"
    );
    let (rc, out, _) = vfield(&["inspect", d.join("waymo-kitti-format-sample").to_str().unwrap(), "--json"]);
    assert_eq!(rc, 0);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["layout"], "waymo-kitti");
    assert_eq!(v["frames"][0]["points"], 800);
}

#[test]
fn inspect_crashd_layout() {
    use crashd_io::crashd::{CarKind, CrashdCar, CrashdCategory, CrashdWriter, Damage, Intensity};
    let dir = tempfile::tempdir().unwrap();
    let w = CrashdWriter::new(dir.path()).unwrap();
    let dmg = CrashdCategory::damaged(21, CarKind::Rare, Damage::Linear, Intensity::Hard);
    let car = CrashdCar {
        box3: vfield_geom::Box3::new([15.0, 1.0, -0.9], [4.0, 1.7, 1.5], 0.4),
        occluded: 0,
        truncated: 0.0,
    };
    for cat in [dmg.clone(), dmg.clean_twin()] {
        let fw = w.folder(&cat).unwrap();
        fw.write_frame("000001", &[[1.0, 2.0, 3.0, 0.0]; 10], &[car, car]).unwrap();
        fw.finish().unwrap();
    }
    let (rc, out, err) = vfield(&["inspect", dir.path().to_str().unwrap(), "--json"]);
    assert_eq!(rc, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["layout"], "crashd");
    assert_eq!(v["frames"].as_array().unwrap().len(), 2);
    assert_eq!(v["frames"][0]["objects"]["car"], 2);
    assert_eq!(v["frames"][0]["twin"], "clean_ex21/000001");
    let (rc, text, _) = vfield(&["inspect", dir.path().to_str().unwrap()]);
    assert_eq!(rc, 0);
    assert!(
        text.contains("21_linear_unusual_hard") && text.contains("rare crash") && text.contains("rare clean"),
        "{text}"
    );
}

#[test]
fn inspect_reports_each_broken_file() {
    let dir = tempfile::tempdir().unwrap();
    let t = dir.path().join("training");
    for sub in ["velodyne", "label_2"] {
        std::fs::create_dir_all(t.join(sub)).unwrap();
    }
    std::fs::write(t.join("velodyne/000000.bin"), [0u8; 32]).unwrap();
    std::fs::write(t.join("velodyne/000001.bin"), [0u8; 17]).unwrap();
    std::fs::write(t.join("velodyne/000002.bin"), [0u8; 16]).unwrap();
    std::fs::write(t.join("label_2/000000.txt"), "Car 0 0 0 1 2 3 4 1.5 1.6 3.9 1 1 10 0\n").unwrap();
    std::fs::write(t.join("label_2/000002.txt"), "Car 0 0 0 1 2 3 4 1.5 oops 3.9 1 1 10 0\n").unwrap();
    let (rc, out, err) = vfield(&["inspect", dir.path().to_str().unwrap(), "--json"]);
    assert_ne!(rc, 0);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["frames"].as_array().unwrap().len(), 1);
    let problems = v["problems"].as_array().unwrap();
    assert_eq!(problems.len(), 2, "{problems:?}");
    assert!(problems[0]["file"].as_str().unwrap().ends_with("velodyne/000001.bin"));
    assert!(problems[0]["error"].as_str().unwrap().contains("not a multiple of the point size 16"));
    assert!(
        problems[1]["error"].as_str().unwrap().ends_with("label_2/000002.txt:1:23: expected a finite number: \"oops\""),
        "{problems:?}"
    );
    assert!(err.contains("000001.bin") && err.contains("000002.txt"), "{err}");
    let (rc, text, _) = vfield(&["inspect", dir.path().to_str().unwrap()]);
    assert_ne!(rc, 0);
    assert!(text.contains("problems (2):"), "{text}");
    let (rc, _, err) = vfield(&["inspect", dir.path().join("nothing").to_str().unwrap()]);
    assert_ne!(rc, 0);
    assert!(err.contains("nothing"), "{err}");
}
