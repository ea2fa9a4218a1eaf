//! `vfield demo`: a self-contained look at the deformation, with no data on disk: a car-shaped cloud, a random
//! field per Table 5 variant, and what each moved.

use anyhow::{Context, Result, bail};
use nalgebra::Point3;
use vfield_geom::field::{FieldIndex, FieldParams, Variant, VectorField};
use vfield_geom::rng::SplitMix64;
use vfield_geom::{Box3, relative_rotation};

/// Arguments of `vfield demo`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Seed of the random field and of the toy car.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Points on the toy car (1 to 1000000).
    #[arg(long, default_value_t = 2000, value_parser = points_arg)]
    pub points: usize,
}

/// The most points of the toy car: a million points take 16 MB and a few seconds; more is a typo.
pub const MAX_POINTS: usize = 1_000_000;

fn points_arg(s: &str) -> Result<usize, String> {
    super::sim::parse_count(s, MAX_POINTS, "points")
}

/// Points on the two faces of a box that a sensor at the origin sees, plus ground points around it.
fn toy_car(b: &Box3, n: usize, rng: &mut SplitMix64) -> Vec<[f32; 4]> {
    (0..n)
        .map(|i| {
            let q = if i % 2 == 0 {
                Point3::new(-0.5 * b.l(), rng.uniform(-0.5, 0.5) * b.w(), rng.uniform(-0.5, 0.5) * b.h())
            } else {
                Point3::new(rng.uniform(-0.5, 0.5) * b.l(), 0.5 * b.w(), rng.uniform(-0.5, 0.5) * b.h())
            };
            let p = b.velo_from_local(&q);
            [p.x as f32, p.y as f32, p.z as f32, 0.4]
        })
        .collect()
}

/// Runs the demo.
///
/// # Errors
/// A point count out of range, or the default lattice cannot be built.
pub fn run(args: &Args) -> Result<()> {
    if args.points == 0 || args.points > MAX_POINTS {
        bail!("--points {}: expected 1 to {MAX_POINTS}", args.points);
    }
    let mut rng = SplitMix64::new(args.seed);
    let car = Box3::new([14.0, 3.0, -0.95], [3.9, 1.6, 1.56], 0.3);
    let origin = Point3::origin();
    let points = toy_car(&car, args.points, &mut rng);
    println!(
        "toy car: {} points, box {:.2} x {:.2} x {:.2} m at ({:.1}, {:.1}), relative rotation {:.1} deg",
        points.len(),
        car.l(),
        car.w(),
        car.h(),
        car.center.x,
        car.center.y,
        relative_rotation(&car, &origin).to_degrees()
    );
    println!("{:<10} {:>3} {:>17} {:>7} {:>10} {:>10}", "variant", "k", "aggregation", "ray", "mean cm", "max cm");
    for v in [Variant::NoLearn, Variant::Unleash, Variant::Ray, Variant::Full] {
        let params = FieldParams::default().with_variant(v);
        let index = FieldIndex::new(&params).context("building the default lattice")?;
        let mut field = VectorField::random_uniform(index.lattice(), params.eps, args.seed);
        field.project_linf(params.eps);
        let plan = index.plan(&points, &car, &origin, &params);
        let m = plan.displacements(&field)?;
        let norms: Vec<f32> = m.iter().map(|d| (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()).collect();
        let mean = norms.iter().sum::<f32>() / norms.len().max(1) as f32;
        let max = norms.iter().copied().fold(0.0, f32::max);
        println!(
            "{:<10} {:>3} {:>17} {:>7} {:>10.2} {:>10.2}",
            v.name(),
            params.effective_k(),
            params.aggregation.name(),
            params.ray_constraint,
            100.0 * mean,
            100.0 * max
        );
    }
    println!("(random fields with |v|_inf <= eps = 0.30 m; learned fields come from `vfield-core`)");
    Ok(())
}
