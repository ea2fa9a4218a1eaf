//! A close-up bird's-eye view of one damaged car next to its clean twin (same place, same sensor seed):
//! `cargo run --release -p vfield-sim --example crash_closeup -- [scene] [png]`
//! (defaults: scene 2, docs/figures/sim_crash_closeup.png). Brighter = higher above the ground.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use vfield_sim::dataset::{crash_category, render_crash_pair};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let scene: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(2);
    let out = args.get(2).map_or_else(
        || {
            crashd_io::sample_data::manifest_dir(env!("CARGO_MANIFEST_DIR"))
                .join("../../docs/figures/sim_crash_closeup.png")
        },
        PathBuf::from,
    );
    let (damaged, clean) = render_crash_pair(0, scene).unwrap();
    // The nearest car of the scene.
    let (k, obj) = damaged
        .scene
        .objects
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.box3.bev_distance().total_cmp(&b.1.box3.bev_distance()))
        .unwrap();
    let b = obj.box3;
    let (half_m, px_per_m) = (3.5f64, 60.0f64);
    let size = (2.0 * half_m * px_per_m) as usize;
    let mut img = vec![0u8; 2 * size * size];
    for (panel, f) in [&damaged, &clean].into_iter().enumerate() {
        for (p, &inst) in f.points.iter().zip(&f.scan.instance) {
            if inst as usize != obj.instance {
                continue;
            }
            // Car frame: heading up in the image.
            let q = b.local_from_velo(&nalgebra::Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])));
            let (row, col) = ((half_m - q.x) * px_per_m, (half_m - q.y) * px_per_m);
            if row < 0.0 || col < 0.0 || row >= size as f64 || col >= size as f64 {
                continue;
            }
            let v = (80.0 + 110.0 * (q.z + 0.5 * b.size.z)).clamp(60.0, 255.0) as u8;
            let idx = row as usize * 2 * size + panel * size + col as usize;
            img[idx] = img[idx].max(v);
        }
    }
    let file = std::fs::File::create(&out).unwrap();
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), (2 * size) as u32, size as u32);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header().unwrap().write_image_data(&img).unwrap();
    let d = obj.car.as_ref().and_then(|c| c.damage).unwrap();
    println!(
        "scene {scene} ({:?}), car {k}: {} at {:.1} m, {:?} {:?} {:?}; left damaged, right clean -> {}",
        crash_category(scene),
        obj.car.as_ref().unwrap().shape.model.name(),
        b.bev_distance(),
        d.kind,
        d.side,
        d.severity,
        out.display()
    );
}
