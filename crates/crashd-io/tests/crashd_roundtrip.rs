//! CrashD layout written by `CrashdWriter` and read back by `CrashdDir`: categories, twins, boxes, the corner /
//! pickle cross-check, broken files; the pickle is also read by Python's own `pickle` when python3 is present.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;

use crashd_io::crashd::{
    CarKind, CrashdCar, CrashdCategory, CrashdDir, CrashdOptions, CrashdWriter, Damage, INFOS_FILE, Intensity,
    records_from_value,
};
use crashd_io::pickle::{Value, read_pickle, write_pickle};
use crashd_io::{FrameSource, IoError, load_all};
use vfield_geom::{Box3, wrap_angle};

fn cars(seed: usize) -> Vec<CrashdCar> {
    (0..1 + seed % 4)
        .map(|k| CrashdCar {
            box3: Box3::new(
                [12.0 + 6.0 * k as f64, -8.0 + 4.0 * k as f64 + seed as f64 * 0.1, -0.95],
                [4.1 + 0.1 * k as f64, 1.7, 1.45],
                -2.5 + 1.3 * k as f64 + 0.01 * seed as f64,
            ),
            occluded: (k % 3) as i32,
            truncated: 0.0,
        })
        .collect()
}

fn points(seed: usize) -> Vec<[f32; 4]> {
    (0..100 + seed).map(|i| [i as f32 * 0.1, seed as f32, -1.7, 0.5]).collect()
}

fn write_sample(root: &Path) -> (CrashdCategory, CrashdCategory) {
    let w = CrashdWriter::new(root).unwrap();
    let dmg = CrashdCategory::damaged(21, CarKind::Rare, Damage::Linear, Intensity::Hard);
    let clean = dmg.clean_twin();
    for cat in [&dmg, &clean] {
        let fw = w.folder(cat).unwrap();
        for f in 0..3 {
            fw.write_frame(&format!("{:06}", 100 + f), &points(f), &cars(f)).unwrap();
        }
        fw.finish().unwrap();
    }
    // a second damaged class without a twin
    let other = CrashdCategory::damaged(4, CarKind::Normal, Damage::TBone, Intensity::Light);
    let fw = w.folder(&other).unwrap();
    fw.write_frame("000007", &points(7), &[]).unwrap();
    fw.finish().unwrap();
    (dmg, clean)
}

#[test]
fn write_then_read_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let (dmg, clean) = write_sample(dir.path());
    let src = CrashdDir::open(dir.path(), CrashdOptions::default()).unwrap();
    assert!(src.problems().is_empty(), "{:?}", src.problems());
    assert_eq!(src.len(), 7);
    let frames: Vec<_> = load_all(&src).into_iter().map(Result::unwrap).collect();
    let mut linked = 0;
    for (i, f) in frames.iter().enumerate() {
        assert!(f.meta.warnings.is_empty(), "{:?}", f.meta.warnings);
        let info = f.meta.crashd.as_ref().unwrap();
        let seed: usize = f.id.parse::<usize>().unwrap() % 100;
        assert_eq!(f.points, points(seed));
        let want = if info.category.folder == "04_tbone_normal_light" { vec![] } else { cars(seed) };
        assert_eq!(f.objects.len(), want.len());
        for (o, c) in f.objects.iter().zip(&want) {
            let b = o.box3.unwrap();
            // corners are stored as float32
            assert!((b.center - c.box3.center).norm() < 1e-4, "{b:?} vs {:?}", c.box3);
            assert!((b.size - c.box3.size).norm() < 1e-4);
            assert!(wrap_angle(b.yaw - c.box3.yaw).abs() < 1e-5);
            assert_eq!(o.occlusion, c.occluded);
            assert_eq!(o.class_name, "car");
            assert_eq!(o.class(), crashd_io::Class::Car);
        }
        if let Some(t) = info.twin {
            linked += 1;
            assert_eq!(frames[t].id, f.id);
            assert_eq!(frames[t].meta.crashd.as_ref().unwrap().twin, Some(i));
            assert_ne!(frames[t].meta.crashd.as_ref().unwrap().category.damage, info.category.damage);
        }
    }
    assert_eq!(linked, 6);
    let cats: Vec<_> = src.folders().iter().map(|f| f.category.clone()).collect();
    assert!(cats.contains(&dmg));
    // the clean twin inherits car kind and intensity
    let c = cats.iter().find(|c| c.folder == clean.folder).unwrap();
    assert_eq!((c.car, c.intensity, c.damage), (Some(CarKind::Rare), Some(Intensity::Hard), Damage::Clean));
    assert_eq!(c.group(), "rare clean");
}

#[test]
fn cross_check_warns_on_disagreement_and_reports_broken_files() {
    let dir = tempfile::tempdir().unwrap();
    let (dmg, _) = write_sample(dir.path());
    let folder = dir.path().join(&dmg.folder);
    // move one pickled car by 5 cm
    let pkl = folder.join(INFOS_FILE);
    let v = read_pickle(&pkl).unwrap();
    let mut recs = records_from_value(&v, &pkl).unwrap();
    recs[0].location[0] += 0.05;
    write_pickle(&pkl, &crashd_io::crashd::records_to_value(&recs)).unwrap();
    let src = CrashdDir::open(dir.path(), CrashdOptions::default()).unwrap();
    let i = (0..src.len()).find(|&i| src.frame_key(i).unwrap().0.category.folder == dmg.folder).unwrap();
    let f = src.load(i).unwrap();
    assert_eq!(f.meta.warnings.len(), 1, "{:?}", f.meta.warnings);
    assert!(f.meta.warnings[0].contains("frame 000100 object 0") && f.meta.warnings[0].contains("0.050 m"));
    // a truncated pickle: open still works, the folder's frames fail naming the pickle
    let bytes = std::fs::read(&pkl).unwrap();
    std::fs::write(&pkl, &bytes[..bytes.len() / 2]).unwrap();
    let src = CrashdDir::open(dir.path(), CrashdOptions::default()).unwrap();
    assert_eq!(src.problems().len(), 1);
    let e = src.load(i).unwrap_err();
    assert!(e.to_string().contains(INFOS_FILE), "{e}");
    // an npy of the wrong shape
    let npy = folder.join("anno/000101.npy");
    std::fs::write(&npy, crashd_io::npy::encode_npy_f64(&[2, 3], &[0.0; 6], true)).unwrap();
    std::fs::write(&pkl, &bytes).unwrap();
    let src = CrashdDir::open(dir.path(), CrashdOptions::default()).unwrap();
    let j = (0..src.len()).find(|&j| src.frame_key(j).unwrap().1 == "000101").unwrap();
    assert!(matches!(src.load(j), Err(IoError::Structure { .. })));
    // a .bin that is not whole points
    std::fs::write(folder.join("lidar/000102.bin"), [0u8; 10]).unwrap();
    let k = (0..src.len()).find(|&k| src.frame_key(k).unwrap().1 == "000102").unwrap();
    assert!(matches!(src.load(k), Err(IoError::BinSize { len: 10, .. })));
}

#[test]
fn pickle_is_plain_python() {
    let dir = tempfile::tempdir().unwrap();
    let (dmg, _) = write_sample(dir.path());
    let pkl = dir.path().join(&dmg.folder).join(INFOS_FILE);
    let v = read_pickle(&pkl).unwrap();
    let Value::List(items) = &v else { panic!("not a list") };
    assert_eq!(items.len(), 1 + 2 + 3);
    assert_eq!(items[0].get("frame"), Some(&Value::Str("000100".into())));
    let script = "import pickle,sys; d=pickle.load(open(sys.argv[1],'rb')); \
                  assert isinstance(d,list) and len(d)==6; r=d[0]; \
                  assert r['type']=='car' and len(r['location'])==3 and len(r['dimensions'])==3; \
                  print(r['frame'], round(r['rotation_y'],6), r['occluded'])";
    match std::process::Command::new("python3").arg("-c").arg(script).arg(&pkl).output() {
        Ok(out) => {
            assert!(out.status.success(), "python3: {}", String::from_utf8_lossy(&out.stderr));
            let text = String::from_utf8_lossy(&out.stdout);
            assert!(text.starts_with("000100 "), "{text}");
        }
        Err(e) => eprintln!("skipped the Python check: python3 not runnable ({e})"),
    }
}

fn load_ok(src: &CrashdDir) -> Vec<crashd_io::Frame> {
    load_all(src).into_iter().map(Result::unwrap).collect()
}

#[test]
fn written_pickle_has_the_described_types() {
    let dir = tempfile::tempdir().unwrap();
    let w = CrashdWriter::new(dir.path()).unwrap();
    let fw = w.folder(&CrashdCategory::damaged(4, CarKind::Normal, Damage::TBone, Intensity::Light)).unwrap();
    fw.write_frame("7", &points(1), &cars(2)).unwrap();
    let bad = CrashdCar { truncated: 0.5, ..cars(0)[0] };
    assert!(matches!(fw.write_frame("8", &points(1), &[bad]), Err(IoError::Unwritable { .. })));
    let neg = CrashdCar { box3: Box3::new([10.0, 0.0, -1.0], [4.0, -1.7, 1.5], 0.0), ..cars(0)[0] };
    assert!(matches!(fw.write_frame("9", &points(1), &[neg]), Err(IoError::Unwritable { .. })));
    let pkl = fw.finish().unwrap();
    let Value::List(items) = read_pickle(&pkl).unwrap() else { panic!("not a list") };
    assert_eq!(items.len(), 3);
    for it in &items {
        // `frame` a str even where it is a number; `occluded` and `truncated` ints
        assert_eq!(it.get("frame"), Some(&Value::Str("7".into())));
        assert!(matches!(it.get("occluded"), Some(Value::Int(_))), "{it:?}");
        assert_eq!(it.get("truncated"), Some(&Value::Int(0)));
    }
}

#[test]
fn missing_pickle_is_reported_and_class_names_are_one_case() {
    let dir = tempfile::tempdir().unwrap();
    let (dmg, clean) = write_sample(dir.path());
    std::fs::remove_file(dir.path().join(&clean.folder).join(INFOS_FILE)).unwrap();
    // a pickle that says `Car`, as some converters write it
    let pkl = dir.path().join(&dmg.folder).join(INFOS_FILE);
    let mut recs = records_from_value(&read_pickle(&pkl).unwrap(), &pkl).unwrap();
    recs[0].type_name = "Car".to_string();
    write_pickle(&pkl, &crashd_io::crashd::records_to_value(&recs)).unwrap();
    let src = CrashdDir::open(dir.path(), CrashdOptions::default()).unwrap();
    assert!(src.problems().is_empty(), "{:?}", src.problems());
    assert_eq!(src.warnings().len(), 1, "{:?}", src.warnings());
    let w = &src.warnings()[0];
    assert_eq!(w.frame, clean.folder);
    assert!(w.warning.contains(INFOS_FILE) && w.warning.contains("corners alone"), "{}", w.warning);
    let report = crashd_io::inspect::inspect(crashd_io::layout::open_any(dir.path()).unwrap(), &|| {});
    assert_eq!(report.warnings.first(), Some(w));
    // one spelling over the whole set, whether a box came with a record or not
    let per_class = report.objects_per_class();
    assert_eq!(per_class.keys().collect::<Vec<_>>(), ["car"], "{per_class:?}");
    assert_eq!(per_class["car"], 2 * (1 + 2 + 3));
    for f in load_ok(&src) {
        assert!(f.objects.iter().all(|o| o.class_name == crashd_io::crashd::CAR));
    }
}

/// The two downloads: damaged classes under `a/CrashD_damaged/` (an extra top folder), clean twins under `b/`.
fn write_two_downloads(a: &Path, b: &Path) -> (CrashdCategory, CrashdCategory) {
    let dmg = CrashdCategory::damaged(21, CarKind::Rare, Damage::Linear, Intensity::Hard);
    let other = CrashdCategory::damaged(4, CarKind::Normal, Damage::TBone, Intensity::Light);
    let wd = CrashdWriter::new(&a.join("CrashD_damaged")).unwrap();
    let wc = CrashdWriter::new(b).unwrap();
    for (w, cat) in [(&wd, &dmg), (&wc, &dmg.clean_twin()), (&wd, &other)] {
        let fw = w.folder(cat).unwrap();
        for f in 0..2 {
            fw.write_frame(&format!("{:06}", 100 + f), &points(f), &cars(f)).unwrap();
        }
        fw.finish().unwrap();
    }
    (dmg, other)
}

#[test]
fn several_roots_and_an_extra_top_folder() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let (dmg, _) = write_two_downloads(a.path(), b.path());
    // one root, class folders one level down
    assert_eq!(crashd_io::layout::detect_layout(a.path()).unwrap(), crashd_io::layout::Layout::Crashd);
    assert_eq!(CrashdDir::open(a.path(), CrashdOptions::default()).unwrap().len(), 4);
    let roots = [a.path().to_path_buf(), b.path().to_path_buf()];
    let src = CrashdDir::open_roots(&roots, CrashdOptions::default()).unwrap();
    assert!(src.problems().is_empty() && src.warnings().is_empty(), "{:?} {:?}", src.problems(), src.warnings());
    assert_eq!(src.roots(), roots);
    assert_eq!(src.len(), 6);
    let names: Vec<&str> = src.folders().iter().map(|f| f.category.folder.as_str()).collect();
    assert_eq!(names, ["04_tbone_normal_light", "21_linear_unusual_hard", "clean_ex21"]);
    let frames = load_ok(&src);
    let linked = (0..src.len()).filter(|&i| src.twin(i).is_some()).count();
    assert_eq!(linked, 4);
    for i in 0..src.len() {
        if let Some(t) = src.twin(i) {
            assert_eq!(frames[t].id, frames[i].id);
            assert_eq!(src.frame_key(t).unwrap().0.category.number, Some(21));
        }
    }
    // the order of the roots does not matter; the same root twice is read once
    let swapped = [b.path().to_path_buf(), a.path().to_path_buf(), b.path().to_path_buf()];
    let again = CrashdDir::open_roots(&swapped, CrashdOptions::default()).unwrap();
    assert_eq!(again.len(), 6);
    assert!(again.problems().is_empty());
    assert_eq!((0..6).map(|i| again.twin(i)).collect::<Vec<_>>(), (0..6).map(|i| src.twin(i)).collect::<Vec<_>>());
    // the layout-level entry point, and what it refuses
    let opened = crashd_io::layout::open_roots(&roots).unwrap();
    assert_eq!(opened.source.len(), 6);
    let report = crashd_io::inspect::inspect(opened, &|| {});
    assert_eq!(report.categories.len(), 3);
    let t = report.crashd_totals.as_ref().unwrap();
    assert_eq!((t.scenes, t.damaged_scenes, t.clean_scenes, t.cars), (6, 4, 2, 3 * (1 + 2)));
    assert!(!t.whole_set && t.matches_published.is_none(), "{t:?}");
    assert!(t.summary().contains("not the whole set (2 of 12 damaged classes)"), "{}", t.summary());
    let kitti = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(kitti.path().join("training/velodyne")).unwrap();
    let mixed = [a.path().to_path_buf(), kitti.path().to_path_buf()];
    let e = crashd_io::layout::open_roots(&mixed).unwrap_err();
    assert!(matches!(e, IoError::Structure { .. }) && e.to_string().contains("kitti folder"), "{e}");
    assert!(matches!(crashd_io::layout::open_roots(&[]), Err(IoError::Missing { .. })));
    let empty = tempfile::tempdir().unwrap();
    let e = CrashdDir::open_roots(&[a.path().to_path_buf(), empty.path().to_path_buf()], CrashdOptions::default());
    assert!(matches!(e, Err(IoError::Missing { path, .. }) if path == empty.path()));
    // a class folder of the same name under two roots: the second is skipped, as a problem
    let c = tempfile::tempdir().unwrap();
    let fw = CrashdWriter::new(c.path()).unwrap().folder(&dmg).unwrap();
    fw.write_frame("000100", &points(0), &cars(0)).unwrap();
    fw.finish().unwrap();
    let three = [a.path().to_path_buf(), b.path().to_path_buf(), c.path().to_path_buf()];
    let src = CrashdDir::open_roots(&three, CrashdOptions::default()).unwrap();
    assert_eq!(src.len(), 6);
    assert_eq!(src.problems().len(), 1);
    assert!(src.problems()[0].to_string().contains("already found"), "{}", src.problems()[0]);
}

#[test]
fn unknown_folder_names_are_not_clean_and_separators_keep_the_number() {
    let dir = tempfile::tempdir().unwrap();
    let w = CrashdWriter::new(dir.path()).unwrap();
    let dmg = CrashdCategory::damaged(21, CarKind::Rare, Damage::Linear, Intensity::Hard);
    let clean = CrashdCategory { folder: "clean_ex_21".to_string(), ..dmg.clean_twin() };
    let odd = CrashdCategory { folder: "extra_scenes".to_string(), ..dmg.clean_twin() };
    let other = CrashdCategory::damaged(4, CarKind::Normal, Damage::TBone, Intensity::Light);
    for cat in [&dmg, &clean, &odd] {
        let fw = w.folder(cat).unwrap();
        fw.write_frame("000100", &points(0), &cars(0)).unwrap();
        fw.finish().unwrap();
    }
    // a damaged frame whose only same-id partner is in the unknown folder stays unlinked
    let fw = w.folder(&other).unwrap();
    fw.write_frame("000100", &points(0), &cars(0)).unwrap();
    fw.finish().unwrap();
    let src = CrashdDir::open(dir.path(), CrashdOptions::default()).unwrap();
    assert!(src.problems().is_empty(), "{:?}", src.problems());
    assert_eq!(src.warnings().len(), 1, "{:?}", src.warnings());
    assert_eq!(src.warnings()[0].frame, "extra_scenes");
    assert!(src.warnings()[0].warning.contains("not a CrashD class"), "{}", src.warnings()[0].warning);
    let by_name = |n: &str| (0..src.len()).find(|&i| src.frame_key(i).unwrap().0.category.folder == n).unwrap();
    let (d, c, u, o) = (by_name(&dmg.folder), by_name("clean_ex_21"), by_name("extra_scenes"), by_name(&other.folder));
    let cat = |i: usize| src.frame_key(i).unwrap().0.category.clone();
    assert_eq!((cat(c).number, cat(c).damage, cat(c).car), (Some(21), Damage::Clean, Some(CarKind::Rare)));
    assert_eq!((cat(u).damage, cat(u).group().as_str()), (Damage::Unknown, "unknown"));
    assert_eq!((src.twin(d), src.twin(c)), (Some(c), Some(d)));
    assert_eq!((src.twin(u), src.twin(o)), (None, None));
    let f = src.load(u).unwrap();
    assert_eq!(f.meta.crashd.unwrap().category.damage, Damage::Unknown);
}

#[test]
fn totals_are_compared_when_the_whole_set_is_there() {
    let dir = tempfile::tempdir().unwrap();
    let w = CrashdWriter::new(dir.path()).unwrap();
    let mut n = 0;
    for (i, car) in [CarKind::Normal, CarKind::Rare].into_iter().enumerate() {
        for (j, dmg) in [Damage::Linear, Damage::TBone].into_iter().enumerate() {
            for (k, int) in [Intensity::Light, Intensity::Moderate, Intensity::Hard].into_iter().enumerate() {
                let cat = CrashdCategory::damaged((10 * (i + 1) + 3 * j + k) as u32, car, dmg, int);
                for c in [cat.clone(), cat.clean_twin()] {
                    let fw = w.folder(&c).unwrap();
                    fw.write_frame("000001", &points(1), &cars(1)).unwrap();
                    fw.finish().unwrap();
                    n += 1;
                }
            }
        }
    }
    let report = crashd_io::inspect::inspect(crashd_io::layout::open_any(dir.path()).unwrap(), &|| {});
    let t = report.crashd_totals.as_ref().unwrap();
    assert_eq!((t.scenes, t.cars, t.damaged_classes, t.whole_set), (n, 2 * n, 12, true), "{t:?}");
    assert_eq!((t.published_scenes, t.published_cars, t.matches_published), (15_340, 46_936, Some(false)));
    assert!(t.summary().ends_with("published: 15340 scenes, 46936 cars: differ (files missing or unreadable?)"));
    // said once, as a dataset-wide warning
    let said: Vec<_> = report.warnings.iter().filter(|w| w.frame == "crashd").collect();
    assert_eq!(said.len(), 1, "{:?}", report.warnings);
}

#[test]
fn a_bin_that_fits_three_and_four_floats_is_checked() {
    let dir = tempfile::tempdir().unwrap();
    let (dmg, _) = write_sample(dir.path());
    // a scan of 3 floats per point, 40 points = 480 bytes, which is also 30 points of 4 floats
    let scan: Vec<[f32; 3]> =
        (0..40).map(|i| [8.0 + i as f32, -6.0 + 0.3 * i as f32, if i % 4 == 0 { -0.9 } else { -1.7 }]).collect();
    let bytes: Vec<u8> = scan.iter().flat_map(|p| p.iter().flat_map(|v| v.to_le_bytes())).collect();
    std::fs::write(dir.path().join(&dmg.folder).join("lidar/000101.bin"), &bytes).unwrap();
    let src = CrashdDir::open(dir.path(), CrashdOptions::default()).unwrap();
    let i = (0..src.len())
        .find(|&i| src.frame_key(i).map(|(f, s)| (f.category.folder.as_str(), s)) == Some((&dmg.folder, "000101")))
        .unwrap();
    let f = src.load(i).unwrap();
    assert_eq!(f.points.len(), 40);
    assert_eq!(f.points[3], [11.0, -6.0 + 0.9, -1.7, 0.0]);
    assert_eq!(f.meta.warnings.len(), 1, "{:?}", f.meta.warnings);
    assert!(f.meta.warnings[0].contains("read as 3 floats per point") && f.meta.warnings[0].contains("000101.bin"));
    // without the check it is read as 4, as asked
    let unchecked = CrashdDir::open(dir.path(), CrashdOptions { check_point_width: false, ..CrashdOptions::default() })
        .unwrap()
        .load(i)
        .unwrap();
    assert_eq!(unchecked.points.len(), 30);
    // a plausible 4-float scan whose size fits both (the sample frames of 102 and 105 points) passes untouched
    for f in load_ok(&src) {
        if f.id != "000101" || f.meta.crashd.as_ref().unwrap().category.folder != dmg.folder {
            assert_eq!(f.points, points(f.id.parse::<usize>().unwrap() % 100));
        }
    }
}
