//! Real sample data (../shared/data): every frame loads, point counts, camera-to-LiDAR boxes and points-in-box
//! counts against OpenPCDet's pickles, the mmdetection3d and Waymo pickles. Skipped when the data is absent.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::PathBuf;

use crashd_io::infos::{read_dbinfos, read_infos};
use crashd_io::{BinOptions, Class, FrameSource, KittiDir, KittiOptions, load_all};

fn data_dir() -> Option<PathBuf> {
    crashd_io::sample_data::locate(&crashd_io::sample_data::manifest_dir(env!("CARGO_MANIFEST_DIR")))
}

fn angle_diff(a: f64, b: f64) -> f64 {
    vfield_geom::wrap_angle(a - b).abs()
}

#[test]
fn kitti_every_frame_loads_with_exact_point_counts() {
    let Some(d) = data_dir() else { return };
    let root = d.join("kitti-sample");
    let src = KittiDir::open(&root, KittiOptions::default()).unwrap();
    assert_eq!(src.len(), 6);
    for (i, f) in load_all(&src).into_iter().enumerate() {
        let f = f.unwrap();
        let bytes = std::fs::metadata(src.file("velodyne", &f.id, "bin")).unwrap().len();
        assert_eq!(f.points.len() as u64, bytes / 16, "frame {i}");
        assert!(f.calib.is_some());
        assert!(f.objects.iter().all(|o| o.class() == Class::DontCare || o.box3.is_some()));
    }
    let f1 = src.load(1).unwrap();
    assert_eq!(f1.id, "000001");
    assert_eq!(f1.points.len(), 120_268);
    let names: Vec<&str> = f1.objects.iter().map(|o| o.class_name.as_str()).collect();
    assert_eq!(names, ["Truck", "Car", "Cyclist", "DontCare", "DontCare", "DontCare", "DontCare"]);
    // split files work too
    let val = KittiDir::open(&root, KittiOptions { split: Some("val".into()), ..KittiOptions::default() }).unwrap();
    assert!(val.len() <= 6);
}

#[test]
fn kitti_boxes_and_counts_match_openpcdet_infos() {
    let Some(d) = data_dir() else { return };
    let root = d.join("kitti-sample");
    let src = KittiDir::open(&root, KittiOptions::default()).unwrap();
    let mut checked_boxes = 0;
    let mut checked_counts = 0;
    for split in ["train", "val"] {
        let infos = read_infos(&root.join(format!("kitti_infos_{split}.pkl"))).unwrap();
        assert!(!infos.is_empty());
        for info in infos {
            let frame = src.load_id(&info.id).unwrap();
            assert_eq!(info.point_width, Some(4));
            assert_eq!(info.image_size, frame.meta.image_size, "{}: image size", info.id);
            let cared: Vec<_> = frame.objects.iter().filter(|o| o.class() != Class::DontCare).collect();
            let with_box: Vec<_> = info.objects.iter().filter(|o| o.box_lidar.is_some()).collect();
            assert_eq!(cared.len(), with_box.len(), "{}", info.id);
            for (o, io) in cared.iter().zip(&with_box) {
                assert_eq!(o.class_name, io.name);
                let (a, b) = (o.box3.unwrap(), io.box_lidar.unwrap());
                for k in 0..3 {
                    assert!(
                        (a.center[k] - b.center[k]).abs() < 1e-4,
                        "{} {}: centre {a:?} vs {b:?}",
                        info.id,
                        o.class_name
                    );
                    assert!((a.size[k] - b.size[k]).abs() < 1e-4, "{}: size", info.id);
                }
                assert!(angle_diff(a.yaw, b.yaw) < 1e-4, "{}: yaw {} vs {}", info.id, a.yaw, b.yaw);
                checked_boxes += 1;
            }
            // OpenPCDet counts the points of the camera field of view inside each box.
            let mut fov = frame.clone();
            assert!(crashd_io::kitti::apply_fov_filter(&mut fov, (1242, 375)));
            let boxes: Vec<_> = cared.iter().map(|o| o.box3.unwrap()).collect();
            let counts = vfield_geom::count_points_in_boxes(&fov.points, &boxes, 0.0);
            for (k, io) in with_box.iter().enumerate() {
                assert_eq!(Some(counts[k] as i64), io.num_points, "{} object {k} ({})", info.id, io.name);
                checked_counts += 1;
            }
            for io in info.objects.iter().filter(|o| o.name == "DontCare") {
                assert_eq!(io.num_points, Some(-1));
            }
        }
    }
    assert_eq!(checked_boxes, checked_counts);
    assert!(checked_boxes >= 10, "{checked_boxes}");
    eprintln!("{checked_boxes} boxes and point counts matched");
}

#[test]
fn gt_database_matches_dbinfos() {
    let Some(d) = data_dir() else { return };
    let root = d.join("kitti-sample");
    let db = read_dbinfos(&root.join("kitti_dbinfos_train.pkl")).unwrap();
    assert!(db.len() >= 10);
    for e in &db {
        let pts = crashd_io::read_velodyne_bin(&root.join(&e.path), 4).unwrap();
        assert_eq!(pts.len() as i64, e.num_points_in_gt, "{}", e.path);
    }
    let w = read_dbinfos(&d.join("waymo-kitti-format-sample/waymo_dbinfos_train.pkl")).unwrap();
    assert_eq!(w.len(), 1);
    // mmdetection3d writes the Waymo GT database with the 5 channels it uses (x, y, z, intensity, elongation).
    let wp = crashd_io::read_points(
        &d.join("waymo-kitti-format-sample").join(&w[0].path),
        &BinOptions { point_width: 5, ..BinOptions::default() },
    )
    .unwrap();
    assert_eq!(wp.xyzi.len() as i64, w[0].num_points_in_gt);
}

#[test]
fn kitti_demo_frames() {
    let Some(d) = data_dir() else { return };
    let f134 = d.join("kitti-demo/000134");
    let pts = crashd_io::read_velodyne_bin(&f134.join("000134.bin"), 4).unwrap();
    assert_eq!(pts.len(), 19_097);
    let calib = crashd_io::read_calib_file(&f134.join("000134.txt")).unwrap();
    let labels = crashd_io::read_label_file(&f134.join("000134_gt.txt")).unwrap();
    let count = |c: Class| labels.iter().filter(|o| o.class() == c).count();
    assert_eq!(
        [count(Class::Car), count(Class::Pedestrian), count(Class::Cyclist), count(Class::DontCare)],
        [3, 7, 5, 2]
    );
    assert!(calib.velo_from_imu().is_some());
    // mmdetection3d v1.x info: 6 Car and 4 DontCare camera boxes; its LiDAR point counts agree with ours.
    let f8 = d.join("kitti-demo/000008");
    let infos = read_infos(&f8.join("000008.pkl")).unwrap();
    assert_eq!(infos.len(), 1);
    let info = &infos[0];
    assert_eq!(info.id, "8");
    assert_eq!(info.image_size, Some((1242, 375)));
    let names: Vec<&str> = info.objects.iter().map(|o| o.name.as_str()).collect();
    assert_eq!(names.iter().filter(|n| **n == "Car").count(), 6);
    assert_eq!(names.iter().filter(|n| **n == "DontCare").count(), 4);
    let rig = info.rig.unwrap();
    let pts8 = crashd_io::read_velodyne_bin(&f8.join("000008.bin"), 4).unwrap();
    assert_eq!(pts8.len(), 17_238);
    let cars: Vec<_> = info.objects.iter().filter(|o| o.name == "Car").collect();
    let boxes: Vec<_> = cars.iter().map(|o| rig.velo_from_camera_box(&o.camera_box.unwrap())).collect();
    let counts = vfield_geom::count_points_in_boxes(&pts8, &boxes, 0.0);
    for (c, o) in counts.iter().zip(&cars) {
        assert_eq!(Some(*c as i64), o.num_points, "000008 car");
    }
}

#[test]
fn waymo_sample_loads_with_six_floats() {
    let Some(d) = data_dir() else { return };
    let root = d.join("waymo-kitti-format-sample");
    for id in ["0000000", "1000000"] {
        let p = root.join("training/velodyne").join(format!("{id}.bin"));
        let pts = crashd_io::read_points(&p, &BinOptions::waymo()).unwrap();
        assert_eq!(pts.xyzi.len(), 800);
        assert_eq!(pts.extra_width, 2);
        assert_eq!(pts.extra.len(), 1600);
        assert_eq!(std::fs::metadata(&p).unwrap().len(), 800 * 24);
    }
    let infos = read_infos(&root.join("waymo_infos_train.pkl")).unwrap();
    assert_eq!(infos[0].point_width, Some(6));
    assert_eq!(infos[0].objects[0].name, "Car");
    let val = read_infos(&root.join("waymo_infos_val.pkl")).unwrap();
    assert!(!val.is_empty());
}

#[test]
fn waymo_dir_boxes_from_infos_and_transfer() {
    use crashd_io::waymo::{TransferTransform, WaymoDir, WaymoOptions};
    let Some(d) = data_dir() else { return };
    let root = d.join("waymo-kitti-format-sample");
    let src = WaymoDir::open(&root, WaymoOptions::default()).unwrap();
    assert_eq!(src.len(), 2);
    assert_eq!(src.info_files().len(), 2);
    let infos = read_infos(&root.join("waymo_infos_train.pkl")).unwrap();
    let mut checked = 0;
    for i in 0..src.len() {
        let f = src.load(i).unwrap();
        assert_eq!(f.points.len(), 800);
        assert_eq!(f.meta.extra.as_ref().unwrap().width, 2);
        assert_eq!(f.meta.image_size, Some((1920, 1280)));
        if let Some(info) = infos.iter().find(|x| x.lidar_path.as_deref() == Some(&format!("{}.bin", f.id))) {
            let boxes: Vec<_> = f.objects.iter().map(|o| o.box3.unwrap()).collect();
            // The 800-point test clouds are a crop that misses the car (its num_lidar_pts of 309 comes from the
            // full sweep), so only the box itself is checked: bottom centre raised by h/2.
            assert_eq!(boxes.len(), info.objects.len());
            for (b, o) in boxes.iter().zip(&info.objects) {
                assert_eq!(b, &o.box_lidar.unwrap());
                assert_eq!(f.objects[0].class_name, o.name);
            }
            checked += boxes.len();
        }
        let t = TransferTransform::default();
        let mut g = f.clone();
        t.apply(&mut g);
        assert!(g.points.iter().all(|p| p[0] >= 0.0 && p[0] <= 70.0 && p[1].abs() <= 40.0));
        assert_eq!(g.points.len() + g.meta.filtered_points, f.points.len());
        assert_eq!(g.meta.extra.as_ref().unwrap().data.len(), 2 * g.points.len());
        for (a, b) in g
            .objects
            .iter()
            .zip(f.objects.iter().filter(|o| t.keeps(o.box3.unwrap().center.x, o.box3.unwrap().center.y)))
        {
            assert!((a.box3.unwrap().center.z - (b.box3.unwrap().center.z - 1.6)).abs() < 1e-12);
        }
    }
    assert!(checked >= 1);
}
