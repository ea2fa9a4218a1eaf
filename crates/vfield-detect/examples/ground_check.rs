//! How well `vfield_geom::ground_plane` finds the ground under the labelled cars of a KITTI-layout dataset (e.g. the
//! simulator's): `cargo run --release -p vfield-detect --example ground_check -- DIR [SPLIT] [FRAMES]`. Prints the
//! distribution of (plane height at the box centre - box bottom) over the cars, with the camera-view filter on, as
//! training loads the frames.
#![allow(clippy::unwrap_used, clippy::expect_used)]

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let root = std::path::PathBuf::from(args.get(1).expect("usage: ground_check DIR [SPLIT] [FRAMES]"));
    let split = args.get(2).cloned().unwrap_or_else(|| "train".into());
    let limit: usize = args.get(3).map_or(100, |s| s.parse().unwrap());
    let dir =
        crashd_io::KittiDir::open(&root, crashd_io::KittiOptions { split: Some(split), ..Default::default() }).unwrap();
    let names = ["Car".to_string()];
    let opts = vfield_detect::data::LoadOptions { class_names: &names, fov_filter: true, limit };
    let frames = vfield_detect::data::load(&dir, &root.display().to_string(), &opts).unwrap().frames;
    let (mut err, mut bottoms, mut none) = (Vec::new(), Vec::new(), 0usize);
    for f in &frames {
        let s = &f.sample;
        let Some(g) = vfield_geom::ground_plane(&s.points, &s.boxes) else {
            none += 1;
            continue;
        };
        for b in &s.boxes {
            let bottom = b.center.z - 0.5 * b.h();
            err.push(g.height_at(b.center.x, b.center.y) - bottom);
            bottoms.push(bottom);
        }
    }
    let q = |v: &mut Vec<f64>, p: f64| {
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * p) as usize]
    };
    let mut abs: Vec<f64> = err.iter().map(|e| e.abs()).collect();
    println!(
        "{} frames ({none} without a plane), {} cars: plane - bottom median {:+.3} m, |.| p90 {:.3}, p97 {:.3}, max {:.3}",
        frames.len(),
        err.len(),
        q(&mut err, 0.5),
        q(&mut abs, 0.9),
        q(&mut abs, 0.97),
        q(&mut abs, 1.0)
    );
    println!("box bottoms: min {:+.3} max {:+.3} m", q(&mut bottoms, 0.0), q(&mut bottoms, 1.0));
}
