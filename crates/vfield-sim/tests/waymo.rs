//! The Waymo-like domain end to end: the smoke set is read back by crashd-io's `WaymoDir` exactly (6 channels,
//! boxes, calibration, splits); the paper's transfer transform puts its ground where a KITTI-trained detector
//! expects it; its vehicles are larger than the KITTI-like ones; its sensor puts more points on a car.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::HashMap;

use crashd_io::layout::{Layout, detect_layout};
use crashd_io::manifest::completeness_warnings;
use crashd_io::waymo::{TransferTransform, WaymoDir, WaymoOptions};
use crashd_io::{FrameSource, points::read_points};
use vfield_geom::rng::SplitMix64;
use vfield_sim::car::{self, CarModel, CarShape};
use vfield_sim::dataset::{
    self, DatasetKind, Profile, SimOptions, SimSource, render_waymo_frame, waymo_calib, waymo_objects,
};
use vfield_sim::ground::{Ground, GroundStyle};
use vfield_sim::render::{self, GROUND};
use vfield_sim::scene::{self, ObjectClass, StreetConfig, StreetDomain};
use vfield_sim::sensor::Sensor;
use vfield_sim::waymo::range_image_index;
use vfield_sim::world::World;

#[test]
fn waymo_smoke_dataset_reads_back_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let opts = SimOptions::from_profile(DatasetKind::Waymo, Profile::Smoke, 7, dir.path());
    assert_eq!(opts.command(), "vfield sim waymo --frames 4 --seed 7");
    let summary = dataset::generate(&opts, &|_| {}).unwrap();
    assert_eq!(summary.frames, 4);
    assert_eq!(detect_layout(dir.path()).unwrap(), Layout::WaymoKitti);
    assert!(completeness_warnings(dir.path()).is_empty(), "{:?}", completeness_warnings(dir.path()));
    let calib = waymo_calib().unwrap();
    let rig = calib.rig();
    let all = WaymoDir::open(dir.path(), WaymoOptions::default()).unwrap();
    assert_eq!(all.len(), 4);
    assert_eq!(all.kitti().ids(), ["0000000", "0000001", "1000000", "1000001"]);
    let mut labelled = 0;
    for i in 0..all.len() {
        let frame = all.load(i).unwrap();
        let sim = render_waymo_frame(7, i, &StreetConfig::default()).unwrap();
        assert_eq!(frame.points, sim.points, "frame {i}: points differ from the render");
        assert_eq!(frame.meta.extra, sim.extra, "frame {i}: elongation / range-image index channels");
        let extra = frame.meta.extra.as_ref().unwrap();
        assert_eq!((extra.width, extra.data.len()), (2, 2 * frame.points.len()));
        // Six float32 per point on disk.
        let bin = read_points(frame.meta.lidar_path.as_ref().unwrap(), &crashd_io::BinOptions::waymo()).unwrap();
        assert_eq!(bin.extra_width, 2);
        let bytes = std::fs::metadata(frame.meta.lidar_path.as_ref().unwrap()).unwrap().len();
        assert_eq!(bytes, 24 * frame.points.len() as u64);
        assert_eq!(frame.calib, Some(calib), "frame {i}: calibration");
        let want = waymo_objects(&sim.labels, &rig);
        assert_eq!(frame.objects.len(), want.len());
        for (a, b) in frame.objects.iter().zip(&want) {
            assert_eq!(a.class_name, b.class_name);
            assert_eq!((a.truncation, a.occlusion, a.alpha, a.bbox2d), (b.truncation, b.occlusion, b.alpha, b.bbox2d));
            assert_eq!(a.camera_box, b.camera_box);
            let (x, y) = (a.box3.unwrap(), b.box3.unwrap());
            assert!((x.center - y.center).norm() < 1e-6 && (x.size - y.size).norm() < 1e-6, "{x:?} {y:?}");
            assert!(vfield_geom::wrap_angle(x.yaw - y.yaw).abs() < 1e-6);
            labelled += 1;
        }
        // The written boxes are the render's, to KITTI's two decimals, in the vehicle frame.
        for (o, l) in frame.objects.iter().zip(sim.labels.iter().filter(|l| l.points > 0)) {
            let b = o.box3.unwrap();
            assert!((b.center - l.box3.center).norm() < 0.02 && (b.size - l.box3.size).norm() < 0.02);
        }
        assert!(frame.meta.warnings.is_empty(), "{:?}", frame.meta.warnings);
    }
    assert!(labelled > 0, "no labelled object in the smoke set");
    for (split, n) in [("train", 2), ("val", 2), ("trainval", 4)] {
        let d = WaymoDir::open(dir.path(), WaymoOptions { split: Some(split.to_string()), ..WaymoOptions::default() })
            .unwrap();
        assert_eq!(d.len(), n, "{split}");
    }
    // The generator as a frame source gives the same frames.
    let src = SimSource { kind: DatasetKind::Waymo, seed: 7, frames: 4, street: StreetConfig::default() };
    let (a, b) = (src.load(2).unwrap(), all.load(2).unwrap());
    assert_eq!(
        (a.id.as_str(), &a.points, &a.meta.extra, &a.objects),
        ("1000000", &b.points, &b.meta.extra, &b.objects)
    );
}

#[test]
fn the_transfer_transform_puts_the_ground_at_the_height_kitti_models_expect() {
    let dir = tempfile::tempdir().unwrap();
    let opts = SimOptions { frames: 2, ..SimOptions::from_profile(DatasetKind::Waymo, Profile::Smoke, 3, dir.path()) };
    dataset::generate(&opts, &|_| {}).unwrap();
    let transfer = TransferTransform::default();
    let d = WaymoDir::open(dir.path(), WaymoOptions { transfer: Some(transfer), ..WaymoOptions::default() }).unwrap();
    for i in 0..d.len() {
        let f = d.load(i).unwrap();
        let sim = render_waymo_frame(3, i, &StreetConfig::default()).unwrap();
        // Which points are ground: the render's instance of each ray, found through the range-image index.
        let sensor = dataset::waymo_dataset_sensor(3);
        let ground: HashMap<u32, bool> = (0..sim.scan.points.len())
            .map(|k| {
                let key = range_image_index(&sensor, usize::from(sim.scan.ring[k]), usize::from(sim.scan.col[k]));
                (key as u32, sim.scan.instance[k] == GROUND)
            })
            .collect();
        let extra = f.meta.extra.as_ref().unwrap();
        // Least squares z = a + b x + c y over the ground 6-20 m from the sensor's foot (x = 1.43 m), then the
        // height of that plane under the sensor.
        let (mut ata, mut atz) = (nalgebra::Matrix3::<f64>::zeros(), nalgebra::Vector3::<f64>::zeros());
        let mut zs = Vec::new();
        for (p, e) in f.points.iter().zip(extra.data.chunks(2)) {
            let (x, y, z) = (f64::from(p[0]) - 1.43, f64::from(p[1]), f64::from(p[2]));
            if !ground[&(e[1] as u32)] || !(6.0..20.0).contains(&x.hypot(y)) {
                continue;
            }
            let v = nalgebra::Vector3::new(1.0, x, y);
            ata += v * v.transpose();
            atz += v * z;
            zs.push(z);
        }
        assert!(zs.len() > 1000, "frame {i}: {} ground points", zs.len());
        let plane = ata.try_inverse().unwrap() * atz;
        assert!((plane[0] + 1.6).abs() < 0.2, "frame {i}: ground under the sensor at z = {}", plane[0]);
        zs.sort_by(f64::total_cmp);
        let median = zs[zs.len() / 2];
        assert!((median + 1.6).abs() < 0.2, "frame {i}: median ground z {median}");
        // The camera-view filter a KITTI-trained detector applies keeps the ground and the cars ahead: the frame
        // has the front camera's image size (no image file is written), not KITTI's.
        assert_eq!(f.meta.image_size, Some((1920, 1280)));
        let mut view = f.clone();
        assert!(crashd_io::kitti::apply_fov_filter(&mut view, crashd_io::kitti::DEFAULT_IMAGE_SIZE));
        let ground_ahead = view.points.iter().filter(|p| p[2] < -1.2 && p[0] > 5.0).count();
        assert!(ground_ahead > 1000, "frame {i}: {ground_ahead} ground points ahead in the camera's view");
        for o in f.objects.iter().filter(|o| o.truncation < 0.3 && o.class_name == "Car") {
            let b = o.box3.unwrap();
            let pt = |p: &[f32; 4]| nalgebra::Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
            let inside = view.points.iter().filter(|p| b.contains(&pt(p), 0.0)).count();
            let all = f.points.iter().filter(|p| b.contains(&pt(p), 0.0)).count();
            assert!(inside * 10 >= all * 7, "frame {i}: a visible car keeps {inside} of its {all} points");
        }
        // The crop: nothing behind the car or beyond 70 m ahead / 40 m to the side; boxes lowered with the points.
        assert!(f.points.iter().all(|p| transfer.keeps(f64::from(p[0]), f64::from(p[1]))));
        // (The street's slope is at most 0.015 along x and 0.01 across, its bumps 5 cm.)
        for o in &f.objects {
            let b = o.box3.unwrap();
            let bottom = b.center.z - 0.5 * b.size.z;
            let slack = 0.2 + 0.015 * (b.center.x - 1.43).abs() + 0.01 * b.center.y.abs();
            assert!((bottom + 1.6).abs() < slack, "frame {i}: box bottom at {bottom} at {:?}", b.center);
            // The calibration follows the lowered frame: the lowered box maps to the label's camera box, so a
            // detection written through it lands in the dataset's own camera frame.
            let cam = f.calib.unwrap().rig().camera_from_velo_box(&b);
            let d = (cam.location - o.camera_box.location).norm();
            assert!(d < 1e-6, "frame {i}: lowered box maps {d} m away from its label");
        }
    }
}

fn mean_car_size(domain: &StreetDomain, scenes: u64) -> ([f64; 3], usize) {
    let (mut n, mut s) = (0usize, [0.0f64; 3]);
    for seed in 0..scenes {
        let sc = scene::street_scene_in(1000 + seed, &StreetConfig::default(), domain);
        for o in sc.objects.iter().filter(|o| o.class == ObjectClass::Car) {
            n += 1;
            s[0] += o.box3.size.x;
            s[1] += o.box3.size.y;
            s[2] += o.box3.size.z;
        }
    }
    (s.map(|v| v / n as f64), n)
}

#[test]
fn waymo_vehicles_are_larger_than_the_kitti_kinds() {
    let (k, nk) = mean_car_size(&StreetDomain::kitti(), 40);
    let (w, nw) = mean_car_size(&StreetDomain::waymo(), 40);
    eprintln!("mean car (l, w, h): kitti {k:.3?} ({nk} cars), waymo {w:.3?} ({nw} cars)");
    assert!(nk > 150 && nw > 150, "{nk} / {nw} cars");
    // The US mix (docs/SIM.md, "Waymo-like") is 0.6 m longer, 0.11 m wider, 0.18 m taller on average; the
    // margins leave room for the sampling error of 40 scenes.
    assert!(w[0] > k[0] + 0.4, "length {} vs {}", w[0], k[0]);
    assert!(w[1] > k[1] + 0.06, "width {} vs {}", w[1], k[1]);
    assert!(w[2] > k[2] + 0.1, "height {} vs {}", w[2], k[2]);
}

/// Points on one car `range_m` ahead at `azimuth_deg`, standing on flat ground under `sensor`.
fn points_on_car(sensor: &Sensor, range_m: f64, azimuth_deg: f64) -> usize {
    let shape = CarShape::random(CarModel::Sedan, &mut SplitMix64::new(5));
    let mut mesh = car::build(&shape, 1).merged();
    let z = -sensor.mount_height_m;
    let a = azimuth_deg.to_radians();
    mesh.place(a + 0.3, [range_m * a.cos(), range_m * a.sin(), z]);
    let ground = Ground::flat(z, GroundStyle::Lot { asphalt_albedo: 0.2, bay_m: 2.6 });
    let world = World::new(Some(ground), vec![mesh]);
    let scan = render::scan(&world, sensor, 11);
    scan.instance.iter().filter(|&&i| i == 0).count()
}

#[test]
fn the_top_lidar_puts_more_points_on_a_car_than_the_hdl64() {
    let (w, k) = (dataset::waymo_dataset_sensor(0), dataset::dataset_sensor(0));
    for (range, az) in [(20.0, 0.0), (20.0, 60.0), (40.0, -30.0)] {
        let (pw, pk) = (points_on_car(&w, range, az), points_on_car(&k, range, az));
        eprintln!("car at {range} m, {az} deg: waymo top {pw} points, kitti hdl64 {pk}");
        assert!(pk > 20, "{pk}");
        // 2650 vs 2152 firings per revolution and 0.20-0.25 vs 0.33 degree beam spacing below the horizon.
        assert!(pw as f64 > 1.3 * pk as f64, "{range} m: {pw} vs {pk}");
    }
}
