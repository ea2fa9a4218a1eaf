//! Every file the simulator writes is read back by crashd-io (KITTI and native CrashD layouts; the Waymo layout in
//! `tests/waymo.rs`) and equals what was rendered; the same seed writes the same bytes whatever the thread count.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] functions

mod common;

use common::files;
use crashd_io::crashd::{CrashdDir, CrashdOptions};
use crashd_io::{FrameSource, KittiDir, KittiOptions};
use vfield_sim::dataset::{
    self, DatasetKind, Profile, SimOptions, SimSource, crash_category, crashd_calib, kitti_objects, render_crash_pair,
    render_kitti_frame,
};
use vfield_sim::scene::StreetConfig;

#[test]
fn kitti_smoke_dataset_reads_back_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let opts = SimOptions::from_profile(DatasetKind::Kitti, Profile::Smoke, 7, dir.path());
    let summary = dataset::generate(&opts, &|_| {}).unwrap();
    assert_eq!(summary.frames, 4);
    let calib = crashd_calib().unwrap();
    let rig = calib.rig();
    let all = KittiDir::open(dir.path(), KittiOptions::default()).unwrap();
    assert_eq!(all.len(), 4);
    let mut labelled = 0;
    for i in 0..all.len() {
        let frame = all.load(i).unwrap();
        let sim = render_kitti_frame(7, i, &StreetConfig::default()).unwrap();
        assert_eq!(frame.points, sim.points, "frame {i}: points differ from the render");
        assert_eq!(frame.calib, Some(calib), "frame {i}: calibration");
        let want = kitti_objects(&sim.labels, &rig, false);
        assert_eq!(frame.objects.len(), want.len());
        for (a, b) in frame.objects.iter().zip(&want) {
            assert_eq!(a.class_name, b.class_name);
            assert_eq!((a.truncation, a.occlusion, a.alpha, a.bbox2d), (b.truncation, b.occlusion, b.alpha, b.bbox2d));
            assert_eq!(a.camera_box, b.camera_box);
            match (a.box3, b.box3) {
                (Some(x), Some(y)) => {
                    assert!((x.center - y.center).norm() < 1e-9 && (x.size - y.size).norm() < 1e-9);
                    assert!(vfield_geom::wrap_angle(x.yaw - y.yaw).abs() < 1e-9);
                    labelled += 1;
                }
                (None, None) => assert_eq!(a.class_name, "DontCare"),
                other => panic!("box mismatch {other:?}"),
            }
        }
        assert!(frame.meta.warnings.is_empty(), "{:?}", frame.meta.warnings);
    }
    assert!(labelled > 0, "no labelled object in the smoke set");
    for (split, n) in [("train", 2), ("val", 2), ("trainval", 4)] {
        let d = KittiDir::open(dir.path(), KittiOptions { split: Some(split.to_string()), ..KittiOptions::default() })
            .unwrap();
        assert_eq!(d.len(), n, "{split}");
    }
    let csv = std::fs::read_to_string(dir.path().join("sim_objects.csv")).unwrap();
    assert!(csv.lines().count() > 1 && csv.starts_with("frame,object,class,model"));
}

#[test]
fn crashd_dataset_reads_back_in_both_layouts() {
    let dir = tempfile::tempdir().unwrap();
    // Two scenes: two class folders and their clean twins (the full smoke set runs in the CLI test).
    let opts = SimOptions { frames: 2, ..SimOptions::from_profile(DatasetKind::Crashd, Profile::Smoke, 3, dir.path()) };
    dataset::generate(&opts, &|_| {}).unwrap();
    let calib = crashd_calib().unwrap();
    let native =
        CrashdDir::open(&dir.path().join("crashd"), CrashdOptions { calib: Some(calib), ..CrashdOptions::default() })
            .unwrap();
    assert!(native.problems().is_empty(), "{:?}", native.problems());
    assert!(native.warnings().is_empty(), "{:?}", native.warnings());
    assert_eq!(native.folders().len(), 4);
    assert_eq!(native.len(), 4);
    // The info pickles hold the types of CrashD's format description: `frame` a str, `occluded` and
    // `truncated` ints (always 0 for `truncated`).
    for folder in native.folders() {
        let pkl = folder.dir.join(crashd_io::crashd::INFOS_FILE);
        let crashd_io::pickle::Value::List(items) = crashd_io::pickle::read_pickle(&pkl).unwrap() else {
            panic!("{}: not a list", pkl.display())
        };
        assert!(!items.is_empty());
        for it in &items {
            assert!(matches!(it.get("frame"), Some(crashd_io::pickle::Value::Str(_))), "{it:?}");
            assert!(matches!(it.get("occluded"), Some(crashd_io::pickle::Value::Int(_))), "{it:?}");
            assert_eq!(it.get("truncated"), Some(&crashd_io::pickle::Value::Int(0)));
        }
    }
    let kitti = KittiDir::open(&dir.path().join("kitti"), KittiOptions::default()).unwrap();
    assert_eq!(kitti.len(), 4);
    for i in 0..native.len() {
        let f = native.load(i).unwrap();
        assert!(f.meta.warnings.is_empty(), "{:?}", f.meta.warnings);
        let info = f.meta.crashd.clone().unwrap();
        let twin = native.load(native.twin(i).unwrap()).unwrap();
        assert_eq!(twin.id, f.id, "twins share the frame id");
        let s: usize = f.id.parse().unwrap();
        let (damaged, clean) = render_crash_pair(3, s).unwrap();
        let is_clean = info.category.damage == crashd_io::crashd::Damage::Clean;
        let sim = if is_clean { &clean } else { &damaged };
        assert_eq!(f.points, sim.points);
        assert_eq!(info.category.folder, {
            let c = dataset::crashd_category(&crash_category(s));
            if is_clean { c.clean_twin().folder } else { c.folder }
        });
        // Boxes: the corner arrays hold the rendered boxes (float32), twins have the same boxes.
        assert_eq!(f.objects.len(), sim.labels.len());
        for ((o, l), t) in f.objects.iter().zip(&sim.labels).zip(&twin.objects) {
            let b = o.box3.unwrap();
            assert!((b.center - l.box3.center).norm() < 1e-4 && (b.size - l.box3.size).norm() < 1e-4);
            assert_eq!(o.box3, t.box3);
            assert_eq!(o.occlusion, i32::from(l.occlusion));
        }
        // The KITTI layout holds the same points under id 2s (damaged) / 2s + 1 (clean).
        let k = kitti.load(2 * s + usize::from(is_clean)).unwrap();
        assert_eq!(k.points, f.points);
        assert_eq!(k.objects.len(), f.objects.len(), "every lot car is labelled in the KITTI layout");
    }
    for list in ["val", "crash", "clean"] {
        assert!(dir.path().join("kitti/ImageSets").join(format!("{list}.txt")).is_file());
    }
}

#[test]
fn same_seed_same_bytes_whatever_the_thread_count() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    let c = tempfile::tempdir().unwrap();
    for kind in [DatasetKind::Kitti, DatasetKind::Crashd, DatasetKind::Waymo] {
        let sub = kind.name();
        let base = SimOptions { frames: 2, ..SimOptions::from_profile(kind, Profile::Smoke, 11, a.path()) };
        dataset::generate(&SimOptions { out: a.path().join(sub), threads: Some(1), ..base.clone() }, &|_| {}).unwrap();
        dataset::generate(&SimOptions { out: b.path().join(sub), threads: Some(2), ..base.clone() }, &|_| {}).unwrap();
        dataset::generate(&SimOptions { out: c.path().join(sub), seed: 12, ..base }, &|_| {}).unwrap();
    }
    let (fa, fb, fc) = (files(a.path()), files(b.path()), files(c.path()));
    assert!(fa.len() > 20, "{} files", fa.len());
    assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
    for (k, v) in &fa {
        assert!(fb[k] == *v, "{k} differs between runs with the same seed");
    }
    let differing = fa.iter().filter(|(k, v)| fc.get(*k) != Some(*v)).count();
    assert!(differing > fa.len() / 2, "another seed changed only {differing} files");
}

/// A summary of a dataset's files that any change of the renderer moves and the last bits of the platform's maths
/// do not: every file's name and size, and the label files' contents (two decimals). FNV-1a.
fn summary(root: &std::path::Path) -> u64 {
    let mut h = FNV_OFFSET;
    for (name, bytes) in files(root) {
        fnv1a(&mut h, name.as_bytes());
        fnv1a(&mut h, &(bytes.len() as u64).to_le_bytes());
        if name.contains("label_") && name.ends_with(".txt") {
            fnv1a(&mut h, &bytes);
        }
    }
    h
}

/// FNV-1a's starting value.
const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;

/// Feeds `bytes` into the FNV-1a hash `h`.
fn fnv1a(h: &mut u64, bytes: &[u8]) {
    for b in bytes {
        *h ^= u64::from(*b);
        *h = h.wrapping_mul(0x0100_0000_01b3);
    }
}

/// FNV-1a over the style and the box of every car in a lot of each of the 12 CrashD classes
/// (`dataset::crash_lot` of `seed`), without rendering a sweep.
fn crashd_lots_summary(seed: u64) -> u64 {
    let mut h = FNV_OFFSET;
    for index in 0..12 {
        let pair = dataset::crash_lot(seed, index);
        for object in &pair.clean.objects {
            let car = object.car.as_ref().expect("a lot holds cars");
            let b = &object.box3;
            let text = format!(
                "{index} {} {:.4} {:.4} {:.4} {:.4} {:.4} {:.4} {:.4};",
                car.shape.model.name(),
                b.center[0],
                b.center[1],
                b.center[2],
                b.size[0],
                b.size[1],
                b.size[2],
                b.yaw
            );
            fnv1a(&mut h, text.as_bytes());
        }
    }
    h
}

#[test]
fn each_render_version_names_what_is_rendered() {
    // (kind, the version these files are, their summary): when the renderer's output changes, bump
    // `DatasetKind::render_version` and write the new summary and version here. (CrashD-like version 1, the
    // damage before its calibration, was 0x88e4_89a0_d228_ea9f without the lots' summary; version 2, rare styles
    // drawn evenly, 0x6c6a_c90e_3efb_1833 with it.)
    let rendered = [
        (DatasetKind::Kitti, 1, 0xa369_7933_c617_8fda),
        (DatasetKind::Crashd, 3, 0xe955_0d15_6360_3db6),
        (DatasetKind::Waymo, 1, 0xad8b_9c68_f9bc_38f9),
    ];
    let dir = tempfile::tempdir().unwrap();
    let mut wrong = Vec::new();
    for (kind, version, expected) in rendered {
        let out = dir.path().join(kind.name());
        let opts = SimOptions { frames: 2, ..SimOptions::from_profile(kind, Profile::Smoke, 11, &out) };
        dataset::generate(&opts, &|_| {}).unwrap();
        let mut got = summary(&out);
        if kind == DatasetKind::Crashd {
            // Two frames render one lot of the first class; the cars of a lot of every class (styles and sizes,
            // no sweep) pin what the other eleven would hold.
            got ^= crashd_lots_summary(11);
        }
        if got != expected || version != kind.render_version() {
            wrong.push(format!(
                "{}: files {got:#018x} (expected {expected:#018x}), version {} (here {version})",
                kind.name(),
                kind.render_version()
            ));
        }
    }
    assert!(
        wrong.is_empty(),
        "the renderer's output changed: bump DatasetKind::render_version and update this table: {wrong:?}"
    );
}

#[test]
fn the_generator_is_a_frame_source() {
    let src = SimSource { kind: DatasetKind::Crashd, seed: 5, frames: 1, street: StreetConfig::default() };
    assert_eq!(src.len(), 2);
    let d = src.load(0).unwrap();
    let c = src.load(1).unwrap();
    assert_eq!(d.objects.len(), c.objects.len());
    assert!(!d.objects.is_empty());
    assert_ne!(d.points, c.points, "damage changes the sweep");
    assert!(src.load(2).is_err());
    assert_eq!(src.id(1).as_deref(), Some("000001"));
}
