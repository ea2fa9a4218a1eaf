//! Camera <-> LiDAR round trips of `CameraRig` on the real KITTI calibration files of ../shared/data, parsed by
//! crashd-io's own calibration reader.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

use crashd_io::{CameraBox, CameraRig, read_calib_file};
use nalgebra::{Point3, Vector3};
use proptest::prelude::*;
use vfield_geom::Box3;

fn sample_data() -> Option<PathBuf> {
    crashd_io::sample_data::locate(&crashd_io::sample_data::manifest_dir(env!("CARGO_MANIFEST_DIR")))
}

fn rig(path: &Path) -> CameraRig {
    read_calib_file(path).unwrap().rig()
}

fn calib_files() -> Vec<PathBuf> {
    let Some(root) = sample_data() else { return Vec::new() };
    let mut files: Vec<PathBuf> = std::fs::read_dir(root.join("kitti-sample/training/calib"))
        .map(|d| d.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    files.sort();
    files
}

#[test]
fn sample_calibs_are_found() {
    if sample_data().is_some() {
        assert_eq!(calib_files().len(), 6);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn point_and_box_round_trips(
        file in 0usize..6, x in 2.0f64..70.0, y in -30.0f64..30.0, z in -2.5f64..1.0,
        l in 2.0f64..6.0, w in 1.2f64..2.2, h in 1.2f64..2.2, yaw in -std::f64::consts::PI..std::f64::consts::PI
    ) {
        let files = calib_files();
        if files.is_empty() {
            return Ok(());
        }
        let rig = rig(&files[file % files.len()]);
        let p = Point3::new(x, y, z);
        let back = rig.velo_from_rect_point(&rig.rect_from_velo_point(&p));
        prop_assert!((back - p).norm() < 1e-9);

        let b = Box3::new([x, y, z], [l, w, h], yaw);
        let cam = rig.camera_from_velo_box(&b);
        let b2 = rig.velo_from_camera_box(&cam);
        prop_assert!((b2.center - b.center).norm() < 1e-9);
        prop_assert!((b2.size - b.size).norm() < 1e-12);
        prop_assert!(vfield_geom::wrap_angle(b2.yaw - b.yaw).abs() < 1e-12);
        let cam2 = rig.camera_from_velo_box(&b2);
        prop_assert!((cam2.location - cam.location).norm() < 1e-9);
    }
}

#[test]
fn real_label_lands_where_kitti_says() {
    // training/000001: "Car ... 1.67 1.87 3.69 -16.53 2.39 58.49 1.57". OpenPCDet's kitti_infos_train.pkl holds
    // gt_boxes_lidar = [58.7808037, 16.5596352, -0.841110885, 3.69, 1.87, 1.67, -3.14079633] for it (read with
    // Python's pickle); crashd-io's real-data tests compare every box of the pickle.
    let Some(root) = sample_data() else { return };
    let rig = rig(&root.join("kitti-sample/training/calib/000001.txt"));
    let cam = CameraBox {
        location: Point3::new(-16.53, 2.39, 58.49),
        dims_hwl: Vector3::new(1.67, 1.87, 3.69),
        rotation_y: 1.57,
    };
    let b = rig.velo_from_camera_box(&cam);
    assert!((b.center.x - 58.780_803_7).abs() < 1e-4, "{b:?}");
    assert!((b.center.y - 16.559_635_2).abs() < 1e-4, "{b:?}");
    assert!((b.center.z - -0.841_110_885).abs() < 1e-4, "{b:?}");
    assert!((b.yaw - -3.140_796_33).abs() < 1e-6, "{b:?}");
    assert_eq!(b.size, Vector3::new(3.69, 1.87, 1.67));
    assert!(vfield_geom::wrap_angle(b.yaw - -(1.57 + std::f64::consts::FRAC_PI_2)).abs() < 1e-12);
    // its 2D box projects inside the image, near the label's 387.63 181.54 423.81 203.12
    let bb = rig.image_box(&b, (1242.0, 375.0)).unwrap();
    for (a, e) in bb.iter().zip([387.63, 181.54, 423.81, 203.12]) {
        assert!((a - e).abs() < 6.0, "{bb:?}");
    }
}
