//! crashd-io hot paths: reading a 120k-point `.bin` from the page cache against `cat FILE > /dev/null` on the same
//! bytes (measured in the same run), and label-file parsing rate.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::hint::black_box;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use criterion::{Criterion, Throughput, criterion_group};

fn data_dir() -> PathBuf {
    std::env::var_os("VFIELD_SAMPLE_DATA").map(PathBuf::from).unwrap_or_else(|| {
        crashd_io::sample_data::manifest_dir(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data")
    })
}

/// The real training/000001.bin (120,268 points) when present, else a synthetic file of the same size.
fn bin_file(tmp: &Path) -> PathBuf {
    let real = data_dir().join("kitti-sample/training/velodyne/000001.bin");
    if real.is_file() {
        return real;
    }
    let pts: Vec<[f32; 4]> = (0..120_268).map(|i| [i as f32 * 0.001, 1.0, -1.0, 0.5]).collect();
    let p = tmp.join("000001.bin");
    crashd_io::write_velodyne_bin(&p, &pts).unwrap();
    p
}

fn cat_to_null(path: &Path) {
    let st = Command::new("cat").arg(path).stdout(Stdio::null()).status().unwrap();
    assert!(st.success());
}

fn bench_bin(c: &mut Criterion) {
    let tmp = tempfile::tempdir().unwrap();
    let bin = bin_file(tmp.path());
    let bytes = std::fs::read(&bin).unwrap();
    // `cat` of one 1.9 MB file is dominated by starting the process; 64 copies (123 MB) measure its bandwidth.
    let big = tmp.path().join("big.bin");
    let mut all = Vec::with_capacity(bytes.len() * 64);
    for _ in 0..64 {
        all.extend_from_slice(&bytes);
    }
    std::fs::write(&big, &all).unwrap();
    cat_to_null(&big); // warm the page cache
    let mut g = c.benchmark_group("bin");
    g.throughput(Throughput::Bytes(bytes.len() as u64));
    g.bench_function("read_velodyne_bin_120k", |b| {
        b.iter(|| black_box(crashd_io::read_velodyne_bin(black_box(&bin), 4).unwrap()));
    });
    g.bench_function("read_points_into_reused_buffer_120k", |b| {
        let mut buf = crashd_io::Points::default();
        let opts = crashd_io::BinOptions::kitti();
        b.iter(|| {
            crashd_io::read_points_into(black_box(&bin), &opts, &mut buf).unwrap();
            black_box(buf.xyzi.len())
        });
    });
    g.bench_function("parse_points_in_memory_120k", |b| {
        let opts = crashd_io::BinOptions::kitti();
        b.iter(|| black_box(crashd_io::parse_points(black_box(&bytes), &bin, &opts).unwrap()));
    });
    g.throughput(Throughput::Bytes(all.len() as u64));
    g.bench_function("cat_to_dev_null_64x", |b| b.iter(|| cat_to_null(black_box(&big))));
    g.bench_function("read_velodyne_bin_64x", |b| {
        b.iter(|| black_box(crashd_io::read_velodyne_bin(black_box(&big), 4).unwrap()));
    });
    g.finish();
}

fn bench_labels(c: &mut Criterion) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = data_dir().join("kitti-sample/training/label_2");
    let files: Vec<PathBuf> = if dir.is_dir() {
        let mut v: Vec<PathBuf> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).collect();
        v.sort();
        v
    } else {
        let text = "Car 0.00 0 1.85 387.63 181.54 423.81 203.12 1.67 1.87 3.69 -16.53 2.39 58.49 1.57\n".repeat(7);
        (0..6)
            .map(|i| {
                let p = tmp.path().join(format!("{i:06}.txt"));
                std::fs::write(&p, &text).unwrap();
                p
            })
            .collect()
    };
    let texts: Vec<String> = files.iter().map(|f| std::fs::read_to_string(f).unwrap()).collect();
    let mut g = c.benchmark_group("labels");
    g.throughput(Throughput::Elements(files.len() as u64));
    g.bench_function("read_label_file_x6", |b| {
        b.iter(|| {
            for f in &files {
                black_box(crashd_io::read_label_file(black_box(f)).unwrap());
            }
        });
    });
    g.bench_function("parse_labels_in_memory_x6", |b| {
        b.iter(|| {
            for (t, f) in texts.iter().zip(&files) {
                black_box(crashd_io::parse_labels(black_box(t), f).unwrap());
            }
        });
    });
    g.finish();
    let calib = data_dir().join("kitti-sample/training/calib/000001.txt");
    if calib.is_file() {
        c.bench_function("read_calib_file", |b| b.iter(|| black_box(crashd_io::read_calib_file(&calib).unwrap())));
    }
    let pkl = data_dir().join("kitti-sample/kitti_infos_train.pkl");
    if pkl.is_file() {
        c.bench_function("read_infos_kitti_train_pkl", |b| {
            b.iter(|| black_box(crashd_io::infos::read_infos(&pkl).unwrap()));
        });
    }
}

/// The target compares two numbers measured at different moments; on a shared 2-core machine the load drifts
/// between them. This measures both alternately, round by round, and prints the median ratio of bandwidths.
fn interleaved_bin_vs_cat() {
    let tmp = tempfile::tempdir().unwrap();
    let bin = bin_file(tmp.path());
    let bytes = std::fs::read(&bin).unwrap();
    let big = tmp.path().join("big.bin");
    std::fs::write(&big, bytes.repeat(64)).unwrap();
    cat_to_null(&big);
    let mut ratios = Vec::new();
    let (mut ours_best, mut cat_best) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..15 {
        let t = std::time::Instant::now();
        for _ in 0..64 {
            black_box(crashd_io::read_velodyne_bin(&bin, 4).unwrap());
        }
        let ours = t.elapsed().as_secs_f64();
        let t = std::time::Instant::now();
        cat_to_null(&big);
        let cat = t.elapsed().as_secs_f64();
        ratios.push(cat / ours);
        ours_best = ours_best.min(ours);
        cat_best = cat_best.min(cat);
    }
    ratios.sort_by(f64::total_cmp);
    let gb = (bytes.len() * 64) as f64 / 1e9;
    println!(
        "interleaved, 15 rounds of (64 x read_velodyne_bin of {} bytes, cat of the 64x file > /dev/null): \
         median bandwidth ratio ours/cat = {:.2}; best rounds {:.2} GB/s vs {:.2} GB/s",
        bytes.len(),
        ratios[ratios.len() / 2],
        gb / ours_best,
        gb / cat_best
    );
}

criterion_group!(benches, bench_bin, bench_labels);

fn main() {
    interleaved_bin_vs_cat();
    benches();
    Criterion::default().configure_from_args().final_summary();
}
