//! Synthetic scenes for the end-to-end tests: a ground plane and cars sampled on the box faces the sensor sees,
//! all from a seed, so the tests need no data on disk; and the SIGKILL helper of the resumption tests.
#![allow(dead_code, clippy::panic, clippy::expect_used)]

use vfield_detect::Sample;
use vfield_geom::Box3;
use vfield_geom::rng::SplitMix64;

/// Points on the faces of `b` that face the origin, about `density` per square metre.
pub fn car_points(b: &Box3, density: f64, rng: &mut SplitMix64) -> Vec<[f32; 4]> {
    let mut out = Vec::new();
    let (l, w, h) = (b.l(), b.w(), b.h());
    // (normal in local frame, the two spanning half-extents)
    let faces: [([f64; 3], f64, f64); 5] = [
        ([1.0, 0.0, 0.0], w, h),
        ([-1.0, 0.0, 0.0], w, h),
        ([0.0, 1.0, 0.0], l, h),
        ([0.0, -1.0, 0.0], l, h),
        ([0.0, 0.0, 1.0], l, w),
    ];
    let to_sensor = nalgebra::Point3::origin() - b.center;
    for (n, a, c) in faces {
        let nv = b.rotation() * nalgebra::Vector3::from(n);
        if nv.dot(&to_sensor) <= 0.0 {
            continue;
        }
        let count = (a * c * density) as usize;
        for _ in 0..count {
            let u = rng.uniform(-0.5, 0.5);
            let v = rng.uniform(-0.5, 0.5);
            let q = match n {
                [x, 0.0, 0.0] => [x * 0.5 * l, u * w, v * h],
                [0.0, y, 0.0] => [u * l, y * 0.5 * w, v * h],
                _ => [u * l, v * w, 0.5 * h],
            };
            let p = b.velo_from_local(&nalgebra::Point3::from(q));
            out.push([p.x as f32, p.y as f32, p.z as f32, 0.5]);
        }
    }
    out
}

/// A scene inside the tiny profile's range (x 0..25.6, y -12.8..12.8): ground at z = -1.73 and `cars` cars that
/// do not overlap.
pub fn scene(id: &str, cars: usize, seed: u64) -> Sample {
    let mut rng = SplitMix64::new(seed);
    let mut boxes: Vec<Box3> = Vec::new();
    let mut tries = 0;
    while boxes.len() < cars && tries < 1000 {
        tries += 1;
        let l = rng.uniform(3.6, 4.4);
        let w = rng.uniform(1.5, 1.8);
        let h = rng.uniform(1.4, 1.6);
        let b = Box3::new(
            [rng.uniform(5.0, 22.0), rng.uniform(-9.0, 9.0), -1.73 + 0.5 * h],
            [l, w, h],
            rng.uniform(-std::f64::consts::PI, std::f64::consts::PI),
        );
        if boxes.iter().all(|o| (o.center - b.center).norm() > 5.0) {
            boxes.push(b);
        }
    }
    let mut points = Vec::new();
    for b in &boxes {
        points.extend(car_points(b, 60.0, &mut rng));
    }
    // Sparse ground with a little noise.
    for _ in 0..1500 {
        let x = rng.uniform(0.5, 25.5);
        let y = rng.uniform(-12.5, 12.5);
        let z = -1.73 + 0.02 * rng.normal();
        points.push([x as f32, y as f32, z as f32, 0.1]);
    }
    let n = boxes.len();
    Sample { id: id.to_string(), points, boxes, classes: vec![0; n] }
}

/// Runs the test `child` of this test binary in a child process with `env_var` set to `dir`, waits until
/// `ready(dir)` holds, and kills it with SIGKILL (`Child::kill` on Unix: no destructor, no flush, exactly
/// `kill -9`). Panics when the child exits first or makes no progress within `timeout`.
pub fn kill_when(
    child: &str,
    env_var: &str,
    dir: &std::path::Path,
    timeout: std::time::Duration,
    ready: impl Fn(&std::path::Path) -> bool,
) {
    let exe = std::env::current_exe().expect("the test binary");
    let mut proc = std::process::Command::new(exe)
        .args(["--exact", child, "--nocapture", "--test-threads", "1"])
        .env(env_var, dir)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("spawning the child");
    let t0 = std::time::Instant::now();
    while !ready(dir) {
        assert!(t0.elapsed() < timeout, "child made no progress");
        if let Ok(Some(status)) = proc.try_wait() {
            panic!("child exited early: {status}");
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    proc.kill().expect("killing the child");
    proc.wait().expect("reaping the child");
}
