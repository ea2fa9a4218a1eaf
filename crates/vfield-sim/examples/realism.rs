//! Realism check: the same statistics on the real KITTI sample frames and on simulated street frames, printed
//! as the Markdown table of docs/SIM.md, plus bird's-eye-view PNGs of one real and one simulated frame.
//!
//! `cargo run --release -p vfield-sim --example realism -- [frames] [png dir]` (defaults: 60, docs/figures).
//! The real frames come from `$VFIELD_SAMPLE_DATA/kitti-sample` or `../shared/data/kitti-sample`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

use crashd_io::{FrameSource, KittiDir, KittiOptions};
use rayon::prelude::*;
use vfield_geom::Box3;
use vfield_sim::dataset::{crashd_calib, kitti_objects, render_kitti_frame};
use vfield_sim::scene::StreetConfig;
use vfield_sim::stats::{self, CAR_BINS_M, FrameStats, RANGE_BINS_M};

fn sample_data() -> Option<PathBuf> {
    if let Ok(p) = std::env::var("VFIELD_SAMPLE_DATA") {
        return Some(PathBuf::from(p));
    }
    let p = crashd_io::sample_data::manifest_dir(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data");
    p.is_dir().then_some(p)
}

/// CPU time of this thread in nanoseconds (Linux), so frame times do not count waiting for a busy machine.
fn thread_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

fn write_png(path: &Path, (w, h, px): (u32, u32, Vec<u8>)) {
    let file = std::fs::File::create(path).unwrap();
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header().unwrap().write_image_data(&px).unwrap();
}

fn ring_blocks(s: &FrameStats) -> (f64, f64) {
    // Per frame the segments come top beam first; split each frame's list in its upper and lower half.
    let mut upper = Vec::new();
    let mut lower = Vec::new();
    let per = s.ring_counts.len() / s.frames.max(1);
    for (k, &n) in s.ring_counts.iter().enumerate() {
        if k % per.max(1) < per / 2 { upper.push(n) } else { lower.push(n) }
    }
    let med = |mut v: Vec<usize>| {
        v.sort_unstable();
        v.get(v.len() / 2).copied().unwrap_or(0) as f64
    };
    (med(upper), med(lower))
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let n: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(60);
    let png_dir = args.get(2).map_or_else(
        || crashd_io::sample_data::manifest_dir(env!("CARGO_MANIFEST_DIR")).join("../../docs/figures"),
        PathBuf::from,
    );

    let mut real = FrameStats::default();
    let mut real_bev = None;
    match sample_data().map(|d| d.join("kitti-sample")) {
        Some(root) if root.is_dir() => {
            let dir = KittiDir::open(&root, KittiOptions::default()).unwrap();
            for i in 0..dir.len() {
                let f = dir.load(i).unwrap();
                let cars: Vec<Box3> =
                    f.objects.iter().filter(|o| o.class_name == "Car").filter_map(|o| o.box3).collect();
                real.add(&f.points, &cars);
                if i == 0 {
                    real_bev = Some(stats::bev_raster(&f.points, &cars, 40.0, 8.0));
                }
            }
        }
        _ => eprintln!("no real sample data (set VFIELD_SAMPLE_DATA): the real column stays empty"),
    }
    // The demo frame 000134 is cropped to the camera view: it only adds cars to the points-on-cars rows.
    if let Some(demo) = sample_data().map(|d| d.join("kitti-demo/000134")).filter(|d| d.is_dir()) {
        let points = crashd_io::read_velodyne_bin(&demo.join("000134.bin"), 4).unwrap();
        let calib = crashd_io::read_calib_file(&demo.join("000134.txt")).unwrap();
        let mut objects = crashd_io::read_label_file(&demo.join("000134_gt.txt")).unwrap();
        let cars: Vec<Box3> = objects
            .iter_mut()
            .filter(|o| o.class_name == "Car")
            .filter_map(|o| {
                o.attach_rig(&calib.rig());
                o.box3
            })
            .collect();
        real.add_cars(&points, &cars);
    }

    let rig = crashd_calib().unwrap().rig();
    let street = StreetConfig::default();
    let rendered: Vec<(Vec<[f32; 4]>, Vec<Box3>, f64)> = (0..n)
        .into_par_iter()
        .map(|i| {
            let t0 = thread_cpu_ns();
            let wall = std::time::Instant::now();
            let f = render_kitti_frame(0, i, &street).unwrap();
            let ms = match (t0, thread_cpu_ns()) {
                (Some(a), Some(b)) => (b - a) as f64 / 1e6,
                _ => wall.elapsed().as_secs_f64() * 1e3,
            };
            // Labelled cars as in KITTI: in the camera image, with at least one point.
            let cars = kitti_objects(&f.labels, &rig, false)
                .into_iter()
                .filter(|o| o.class_name == "Car")
                .filter_map(|o| o.box3)
                .collect();
            (f.points, cars, ms)
        })
        .collect();
    let mut sim = FrameStats::default();
    let mut times: Vec<f64> = Vec::with_capacity(n);
    for (pts, cars, ms) in &rendered {
        sim.add(pts, cars);
        times.push(*ms);
    }
    times.sort_by(f64::total_cmp);
    if let Some((pts, cars, _)) = rendered.first() {
        std::fs::create_dir_all(&png_dir).unwrap();
        write_png(&png_dir.join("sim_bev_synthetic.png"), stats::bev_raster(pts, cars, 40.0, 8.0));
        if let Some(r) = real_bev {
            write_png(&png_dir.join("sim_bev_real.png"), r);
        }
    }

    let col = |s: &FrameStats, f: &dyn Fn(&FrameStats) -> String| if s.frames == 0 { "-".to_string() } else { f(s) };
    println!("| statistic | real KITTI ({} frames) | vfield-sim ({} frames) |", real.frames, sim.frames);
    println!("|---|---|---|");
    let row =
        |name: &str, f: &dyn Fn(&FrameStats) -> String| println!("| {name} | {} | {} |", col(&real, f), col(&sim, f));
    row("points per frame", &|s| format!("{:.0}", s.points_per_frame()));
    row("rings found per frame (azimuth-wrap segments)", &|s| format!("{:.1}", s.rings as f64 / s.frames as f64));
    row("points per ring, median", &|s| format!("{:.0}", s.median_ring()));
    row("points per ring, median of the upper / lower half", &|s| {
        let (u, l) = ring_blocks(s);
        format!("{u:.0} / {l:.0}")
    });
    row("ground share (z < -1.4 m)", &|s| format!("{:.3}", s.ground_share()));
    for (k, (lo, hi)) in RANGE_BINS_M.iter().enumerate() {
        let name = if *hi > 150.0 {
            format!("share of points at {lo:.0} m and beyond")
        } else {
            format!("share of points at {lo:.0}-{hi:.0} m")
        };
        row(&name, &|s| format!("{:.3}", s.range_share(k)));
    }
    row("largest range, m", &|s| format!("{:.1}", s.max_range_m));
    row("mean intensity", &|s| format!("{:.3}", s.mean_intensity()));
    row("share of zero intensities", &|s| format!("{:.3}", s.zero_intensity_share()));
    for (k, (lo, hi)) in CAR_BINS_M.iter().enumerate() {
        row(&format!("points per labelled car at {lo:.0}-{hi:.0} m (cars)"), &|s| match s.car_mean(k) {
            Some(m) => format!("{m:.0} ({})", s.car_points[k].0),
            None => "- (0)".to_string(),
        });
    }
    if !times.is_empty() {
        let mean = times.iter().sum::<f64>() / times.len() as f64;
        println!();
        println!(
            "frame time (scene + BVHs + sweep + labels, one core, thread CPU time): mean {mean:.0} ms, median {:.0} ms, max {:.0} ms over {} frames",
            times[times.len() / 2],
            times[times.len() - 1],
            times.len()
        );
    }
}
