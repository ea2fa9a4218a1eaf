//! Dumps seeded deformation inputs and outputs as little-endian `.npy` files plus a JSON manifest, and times the
//! 2,000-point k = 2 car, for the numpy + scipy cross-check in `scripts/crosscheck_field.py`.
//!
//! Usage: `cargo run --release -p vfield-geom --example deform_dump -- DIR [--reps N]`
//!
//! Every case runs `FieldIndex::deform` (points moved in place) and `DeformPlan::displacements` on the plan it
//! returned, so both public paths are checked against the independent Python formula.

#[path = "../benches/support/bench_car.rs"]
mod support;
use std::error::Error;
use std::fs;
use std::hint::black_box;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;
use support::bench_car;

use nalgebra::Point3;
use serde_json::{Value, json};
use vfield_geom::Box3;
use vfield_geom::field::{Aggregation, FieldIndex, FieldParams, VectorField};
use vfield_geom::rng::SplitMix64;

type Res<T> = Result<T, Box<dyn Error>>;

/// One element type of an `.npy` array.
trait NpyElem: Copy {
    const DESCR: &'static str;
    fn put(self, out: &mut Vec<u8>);
}
impl NpyElem for f32 {
    const DESCR: &'static str = "<f4";
    fn put(self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
}
impl NpyElem for f64 {
    const DESCR: &'static str = "<f8";
    fn put(self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
}
impl NpyElem for u32 {
    const DESCR: &'static str = "<u4";
    fn put(self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
}

/// Writes a C-order `.npy` (format 1.0) atomically: temp file in the same folder, then rename.
fn write_npy<T: NpyElem>(path: &Path, shape: &[usize], data: &[T]) -> Res<()> {
    let expected: usize = shape.iter().product();
    if expected != data.len() {
        return Err(format!("{}: shape {shape:?} does not hold {} values", path.display(), data.len()).into());
    }
    let dims = match shape {
        [n] => format!("{n},"),
        _ => shape.iter().map(usize::to_string).collect::<Vec<_>>().join(", "),
    };
    let mut header = format!("{{'descr': '{}', 'fortran_order': False, 'shape': ({dims}), }}", T::DESCR);
    // magic (6) + version (2) + length (2) + header + '\n' must be a multiple of 64 (numpy's alignment).
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let header_len = u16::try_from(header.len())?;
    let mut bytes = Vec::with_capacity(10 + header.len() + data.len() * 8);
    bytes.extend_from_slice(b"\x93NUMPY\x01\x00");
    bytes.extend_from_slice(&header_len.to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    for &x in data {
        x.put(&mut bytes);
    }
    write_atomic(path, &bytes)
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Res<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    {
        let mut f = fs::File::create(&tmp).map_err(|e| format!("{}: {e}", tmp.display()))?;
        f.write_all(bytes).map_err(|e| format!("{}: {e}", tmp.display()))?;
        f.sync_all()?;
    }
    fs::rename(&tmp, path).map_err(|e| format!("{} -> {}: {e}", tmp.display(), path.display()))?;
    Ok(())
}

/// A LiDAR-like car: `n_car` points, most on the faces that look at the sensor (kept 1-20 mm inside so that
/// f32 rounding cannot move them across a face), the rest inside; then `n_clutter` points in a shell 5-50 cm
/// outside the box (must never move). The 4th channel is the point's index, to check that order is kept.
fn lidar_car(b: &Box3, origin: &Point3<f64>, n_car: usize, n_clutter: usize, seed: u64) -> Vec<[f32; 4]> {
    let mut rng = SplitMix64::new(seed);
    let half = b.size * 0.5;
    let o_local = b.local_from_velo(origin);
    // Faces whose outward normal points towards the sensor: (axis, sign).
    let faces: Vec<(usize, f64)> =
        (0..3).flat_map(|a| [(a, 1.0), (a, -1.0)]).filter(|&(a, s)| s * o_local[a] > half[a]).collect();
    let mut pts = Vec::with_capacity(n_car + n_clutter);
    for i in 0..n_car {
        let mut q =
            Point3::new(rng.uniform(-half.x, half.x), rng.uniform(-half.y, half.y), rng.uniform(-half.z, half.z));
        if i % 4 != 0 && !faces.is_empty() {
            let (a, s) = faces[rng.below(faces.len())];
            q[a] = s * (half[a] - rng.uniform(0.001, 0.02));
        }
        let p = b.velo_from_local(&q);
        pts.push([p.x as f32, p.y as f32, p.z as f32, pts.len() as f32]);
    }
    for _ in 0..n_clutter {
        // Pick an axis to be outside on, by 5-50 cm; the other two anywhere around the box.
        let a = rng.below(3);
        let mut q = Point3::new(
            rng.uniform(-half.x - 0.5, half.x + 0.5),
            rng.uniform(-half.y - 0.5, half.y + 0.5),
            rng.uniform(-half.z - 0.5, half.z + 0.5),
        );
        let s = if rng.next_f64() < 0.5 { -1.0 } else { 1.0 };
        q[a] = s * (half[a] + rng.uniform(0.05, 0.5));
        let p = b.velo_from_local(&q);
        pts.push([p.x as f32, p.y as f32, p.z as f32, pts.len() as f32]);
    }
    pts
}

/// A yaw-0 box whose faces are exactly representable, with points exactly on its faces, edges and corners
/// (inside: boundary included) and just past them (outside by one f32 ulp).
fn boundary_car(n: usize, seed: u64) -> (Box3, Vec<[f32; 4]>) {
    let b = Box3::new([10.0, 2.0, -1.0], [4.0, 2.0, 1.5], 0.0);
    let (lo, hi) = ([8.0f32, 1.0, -1.75], [12.0f32, 3.0, -0.25]);
    let mut rng = SplitMix64::new(seed);
    let mut pts = Vec::with_capacity(n);
    for i in 0..n {
        let mut p = [0.0f32; 3];
        for a in 0..3 {
            p[a] = rng.uniform(f64::from(lo[a]), f64::from(hi[a])) as f32;
        }
        // Snap one to three coordinates onto a face, and every third snapped point one ulp outside.
        let snaps = 1 + i % 3;
        for _ in 0..snaps {
            let a = rng.below(3);
            let upper = rng.next_f64() < 0.5;
            p[a] = if upper { hi[a] } else { lo[a] };
            if i % 3 == 2 {
                p[a] = if upper { p[a].next_up() } else { p[a].next_down() };
            }
        }
        pts.push([p[0], p[1], p[2], i as f32]);
    }
    (b, pts)
}

#[derive(Debug)]
struct Object {
    name: String,
    b: Box3,
    origin: Point3<f64>,
    points: Vec<[f32; 4]>,
    eps: f64,
}

type Spec = (&'static str, [f64; 3], [f64; 3], f64, [f64; 3], f64);

fn objects() -> Vec<Object> {
    let o = Point3::origin();
    let mut out = Vec::new();
    let (b, points) = bench_car(2000, 7);
    out.push(Object { name: "bench_car".into(), b, origin: o, points, eps: 0.30 });
    // (name, centre, size (l, w, h), yaw, sensor origin, eps)
    let specs: [Spec; 5] = [
        ("front_left", [8.0, 4.0, -0.8], [4.2, 1.75, 1.5], -2.5, [0.0; 3], 0.30),
        ("far_small", [31.0, -12.0, -1.0], [3.6, 1.55, 1.45], 3.0, [0.0; 3], 0.30),
        ("behind_moved_sensor", [-12.0, 5.0, -0.9], [4.8, 1.9, 1.7], 1.2, [0.5, -0.3, 0.2], 0.30),
        ("default_size", [6.0, -1.5, -0.75], [4.6, 1.8, 1.6], 0.8, [0.0; 3], 0.15),
        ("side_long", [2.0, -9.0, -0.9], [5.5, 2.1, 2.0], -1.3, [0.0; 3], 0.30),
    ];
    for (i, (name, c, s, yaw, origin, eps)) in specs.into_iter().enumerate() {
        let b = Box3::new(c, s, yaw);
        let origin = Point3::from(origin);
        let points = lidar_car(&b, &origin, 2000, 400, 100 + i as u64);
        out.push(Object { name: name.into(), b, origin, points, eps });
    }
    let (b, points) = boundary_car(600, 55);
    out.push(Object { name: "boundary".into(), b, origin: o, points, eps: 0.30 });
    out
}

fn median_ns(mut v: Vec<u128>) -> u128 {
    v.sort_unstable();
    v.get(v.len() / 2).copied().unwrap_or(0)
}

/// Median wall time of plan + apply (`deform`), of `plan` alone and of `apply` alone, one thread.
fn time_deform(idx: &FieldIndex, field: &VectorField, obj: &Object, params: &FieldParams, reps: usize) -> Res<Value> {
    let mut pts = obj.points.clone();
    let warm = (reps / 10).max(10);
    let (mut t_deform, mut t_plan, mut t_apply) =
        (Vec::with_capacity(reps), Vec::with_capacity(reps), Vec::with_capacity(reps));
    for rep in 0..warm + reps {
        pts.copy_from_slice(&obj.points);
        let t0 = Instant::now();
        let plan = idx.deform(field, black_box(&mut pts), &obj.b, &obj.origin, params)?;
        let dt = t0.elapsed().as_nanos();
        black_box(&plan);
        if rep >= warm {
            t_deform.push(dt);
        }
    }
    for rep in 0..warm + reps {
        let t0 = Instant::now();
        let plan = idx.plan(black_box(&obj.points), &obj.b, &obj.origin, params);
        let dt = t0.elapsed().as_nanos();
        if rep >= warm {
            t_plan.push(dt);
        }
        pts.copy_from_slice(&obj.points);
        let t0 = Instant::now();
        plan.apply(field, black_box(&mut pts))?;
        let dt = t0.elapsed().as_nanos();
        if rep >= warm {
            t_apply.push(dt);
        }
    }
    Ok(json!({
        "reps": reps,
        "threads": 1,
        "n_points": obj.points.len(),
        "deform_median_ns": median_ns(t_deform) as u64,
        "plan_median_ns": median_ns(t_plan) as u64,
        "apply_median_ns": median_ns(t_apply) as u64,
    }))
}

fn box_json(b: &Box3) -> Value {
    json!(b.to_array())
}

fn main() -> Res<()> {
    let mut args = std::env::args().skip(1);
    let mut dir: Option<PathBuf> = None;
    let mut reps = 3000usize;
    while let Some(a) = args.next() {
        match a.as_str() {
            "--reps" => reps = args.next().ok_or("--reps needs a value")?.parse()?,
            _ if dir.is_none() => dir = Some(PathBuf::from(a)),
            _ => return Err(format!("unexpected argument {a:?}").into()),
        }
    }
    let dir = dir.ok_or("usage: deform_dump DIR [--reps N]")?;
    fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;

    let base = FieldParams::default();
    let idx = FieldIndex::new(&base)?;
    let lattice = idx.lattice();
    let roots: Vec<f32> = lattice.roots().iter().flatten().copied().collect();
    write_npy(&dir.join("roots.npy"), &[lattice.len(), 3], &roots)?;

    let amplitude = 0.3;
    let field_seeds = [1u64, 2];
    let fields: Vec<VectorField> =
        field_seeds.iter().map(|&s| VectorField::random_uniform(lattice, amplitude, s)).collect();
    let mut fields_json = Vec::new();
    for (i, (f, seed)) in fields.iter().zip(field_seeds).enumerate() {
        let file = format!("field{i}.npy");
        let flat: Vec<f32> = f.vectors.iter().flatten().copied().collect();
        write_npy(&dir.join(&file), &[f.vectors.len(), 3], &flat)?;
        fields_json.push(json!({ "file": file, "seed": seed, "amplitude": amplitude }));
    }

    let objs = objects();
    let mut objects_json = Vec::new();
    for (oi, o) in objs.iter().enumerate() {
        let file = format!("obj{oi}_points.npy");
        let flat: Vec<f32> = o.points.iter().flatten().copied().collect();
        write_npy(&dir.join(&file), &[o.points.len(), 4], &flat)?;
        objects_json.push(json!({
            "name": o.name,
            "box": box_json(&o.b),
            "origin": [o.origin.x, o.origin.y, o.origin.z],
            "points": file,
            "n_points": o.points.len(),
        }));
    }

    // Every aggregation x k x ray on every object, plus grown-box cases.
    let mut runs: Vec<(usize, usize, FieldParams)> = Vec::new();
    for (oi, o) in objs.iter().enumerate() {
        for aggregation in Aggregation::ALL {
            for k in 1..=3 {
                for ray_constraint in [true, false] {
                    let p = FieldParams { aggregation, k, ray_constraint, eps: o.eps, ..base };
                    runs.push((oi, (oi + k) % fields.len(), p));
                }
            }
        }
    }
    for oi in [1usize, 3] {
        runs.push((oi, 0, FieldParams { box_margin: 0.1, ..base }));
        runs.push((oi, 1, FieldParams { box_margin: 0.25, k: 3, aggregation: Aggregation::Sum, ..base }));
    }

    let mut cases_json = Vec::new();
    let mut total_moved = 0usize;
    for (ci, &(oi, fi, params)) in runs.iter().enumerate() {
        let o = &objs[oi];
        let field = &fields[fi];
        let mut deformed = o.points.clone();
        let plan = idx.deform(field, &mut deformed, &o.b, &o.origin, &params)?;
        let disp = plan.displacements(field)?;
        total_moved += plan.len();
        let stem = format!("case{ci:03}");
        let files = [
            ("point_indices", format!("{stem}_idx.npy")),
            ("displacements", format!("{stem}_disp.npy")),
            ("deformed", format!("{stem}_deformed.npy")),
            ("neighbours", format!("{stem}_nbr.npy")),
            ("weights", format!("{stem}_w.npy")),
        ];
        write_npy(&dir.join(&files[0].1), &[plan.len()], &plan.point_indices)?;
        let flat: Vec<f32> = disp.iter().flatten().copied().collect();
        write_npy(&dir.join(&files[1].1), &[plan.len(), 3], &flat)?;
        let flat: Vec<f32> = deformed.iter().flatten().copied().collect();
        write_npy(&dir.join(&files[2].1), &[deformed.len(), 4], &flat)?;
        write_npy(&dir.join(&files[3].1), &[plan.len(), plan.k], &plan.neighbours)?;
        write_npy(&dir.join(&files[4].1), &[plan.len(), plan.k], &plan.weights)?;
        let mut c = json!({
            "name": format!("{}/{}/k{}/ray-{}/margin{}", o.name, params.aggregation.name(), params.k,
                if params.ray_constraint { "on" } else { "off" }, params.box_margin),
            "object": oi,
            "field": fi,
            "aggregation": params.aggregation.name(),
            "k": params.k,
            "effective_k": plan.k,
            "ray_constraint": params.ray_constraint,
            "eps": params.eps,
            "box_margin": params.box_margin,
            "n_moved": plan.len(),
        });
        for (key, file) in files {
            c[key] = json!(file);
        }
        cases_json.push(c);
    }

    // Timing: the bench car (object 0), default parameters (k = 2, inverse distance, ray on).
    let timing_params = base;
    let mut timing = time_deform(&idx, &fields[0], &objs[0], &timing_params, reps)?;
    timing["object"] = json!(0);
    timing["field"] = json!(0);
    timing["aggregation"] = json!(timing_params.aggregation.name());
    timing["k"] = json!(timing_params.k);
    timing["ray_constraint"] = json!(timing_params.ray_constraint);
    timing["eps"] = json!(timing_params.eps);
    timing["box_margin"] = json!(timing_params.box_margin);
    timing["profile"] = json!(if cfg!(debug_assertions) { "debug" } else { "release" });

    let manifest = json!({
        "version": 1,
        "lattice": {
            "t": lattice.step(),
            "default_box": lattice.default_box(),
            "dims": lattice.dims(),
            "roots": "roots.npy",
            "root_index": "(ix * ny + iy) * nz + iz",
        },
        "fields": fields_json,
        "objects": objects_json,
        "cases": cases_json,
        "timing": timing,
    });
    write_atomic(&dir.join("manifest.json"), serde_json::to_string_pretty(&manifest)?.as_bytes())?;
    let deform_us = timing["deform_median_ns"].as_f64().unwrap_or(f64::NAN) / 1e3;
    println!(
        "wrote {} cases ({} objects, {} moved points) to {}; rust deform (plan + apply) of {} points, k = 2: \
         median {deform_us:.1} us over {reps} reps",
        cases_json.len(),
        objs.len(),
        total_moved,
        dir.display(),
        objs[0].points.len(),
    );
    Ok(())
}
