//! Mutation fuzzing on stable Rust: what the cargo-fuzz targets of `fuzz/` do with libFuzzer, which needs a nightly
//! toolchain. Each parser gets `VFIELD_FUZZ_ITERS` mutated inputs (2,000 in the normal test run, which CI runs;
//! 1,000,000 in the ignored long run), seeded from the real sample files of `../shared/data` (built-in seeds when
//! they are absent) and mutated by a small seeded mutator (1 to 8 stacked edits): bit flips, random and "interesting" bytes, words and
//! text tokens, byte insertion and deletion, chunk duplication, splicing between seeds, truncation; inputs that
//! parse join the corpus, so that later mutations start from valid files too. Every call runs under
//! `catch_unwind`; a panic, or an error that does not name the file, fails the test, with the input saved for replay.
//!
//! Long run (figures in docs/BENCHMARKS.md):
//! `cargo test --release -p crashd-io --test mutation_fuzz -- --ignored --nocapture`
//! (`VFIELD_FUZZ_ITERS` changes the count, `VFIELD_FUZZ_SEED` the random stream, `VFIELD_FUZZ_ONLY=labels,npy`
//! the parsers).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::cell::Cell;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, Once};
use std::time::Instant;

use crashd_io::pickle::{encode_pickle, parse_pickle};
use crashd_io::{BinOptions, NonFinitePolicy, parse_points};
use vfield_geom::rng::SplitMix64;

/// The path every parser is given; an error must start with it.
const P: &str = "fuzz.input";
/// Inputs are capped at this size (seeds are cut to it as well).
const MAX_LEN: usize = 64 * 1024;
/// Corpus entries kept beyond the seeds.
const MAX_CORPUS: usize = 512;

/// What one call of a target found: a parser accepted the input (`Ok(true)`; it then joins the corpus), every
/// parser refused it with a good error (`Ok(false)`), or an error does not name the file (`Err`).
type Outcome = Result<bool, String>;

fn named<T>(r: Result<T, crashd_io::IoError>) -> Outcome {
    match r {
        Ok(_) => Ok(true),
        Err(e) if e.to_string().starts_with(P) => Ok(false),
        Err(e) => Err(format!("error does not name the file: {e}")),
    }
}

/// The outcomes of the parsers fed one input: the first bad error wins, else whether any accepted it.
fn any(outcomes: impl IntoIterator<Item = Outcome>) -> Outcome {
    let mut accepted = false;
    for o in outcomes {
        accepted |= o?;
    }
    Ok(accepted)
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn labels(b: &[u8]) -> Outcome {
    named(crashd_io::parse_labels(&text(b), Path::new(P)))
}

fn calib(b: &[u8]) -> Outcome {
    let p = Path::new(P);
    match crashd_io::parse_calib(&text(b), p) {
        // what parses can be written and parsed back to the same calibration
        Ok(c) => match crashd_io::parse_calib(&c.to_kitti_text(), p) {
            Ok(again) if again == c => Ok(true),
            other => Err(format!("calibration does not round-trip: {other:?}")),
        },
        e => named(e),
    }
}

fn kitti_text(b: &[u8]) -> Outcome {
    let (t, p) = (text(b), Path::new(P));
    any([
        named(crashd_io::kitti::parse_split(&t, p)),
        named(crashd_io::kitti::parse_split_lines(&t, p)),
        named(crashd_io::kitti::parse_plane(&t, p)),
    ])
}

fn bin(b: &[u8]) -> Outcome {
    let p = Path::new(P);
    let mut accepted = false;
    for point_width in 3..=6 {
        for non_finite in [NonFinitePolicy::Error, NonFinitePolicy::Drop] {
            let opts = BinOptions { point_width, non_finite, keep_extra: true };
            let r = parse_points(b, p, &opts);
            if let Ok(pts) = &r {
                let _ = crashd_io::points::implausible_points(&pts.xyzi, point_width > 3);
            }
            accepted |= named(r)?;
        }
    }
    Ok(accepted)
}

fn npy(b: &[u8]) -> Outcome {
    let p = Path::new(P);
    match crashd_io::npy::parse_npy(b, p) {
        Ok(a) => match crashd_io::npy::corners_from_npy(&a, p) {
            Ok(cs) => {
                for c in &cs {
                    let _ = crashd_io::crashd::box_from_corners(c);
                }
                Ok(true)
            }
            e => named(e),
        },
        e => named(e),
    }
}

fn pickle(b: &[u8]) -> Outcome {
    let p = Path::new(P);
    match parse_pickle(b, p) {
        Ok(v) => {
            any([
                named(crashd_io::infos::infos_from_value(&v, p)),
                named(crashd_io::infos::dbinfos_from_value(&v, p)),
                named(crashd_io::crashd::records_from_value(&v, p)),
                // whatever decodes can be written again
                named(encode_pickle(&v, p)),
            ])?;
            Ok(true)
        }
        e => named(e),
    }
}

fn png(b: &[u8]) -> Outcome {
    named(crashd_io::png::parse_png_size(b, Path::new(P)))
}

fn folder_names(b: &[u8]) -> Outcome {
    let name = text(b);
    Ok(match crashd_io::crashd::CrashdCategory::parse(&name) {
        Some(c) => {
            let _ = c.group();
            true
        }
        None => false,
    })
}

/// One parser (or group of parsers fed the same input) and its seeds.
struct Target {
    name: &'static str,
    run: fn(&[u8]) -> Outcome,
    seeds: Vec<Vec<u8>>,
}

// ---------------------------------------------------------------------------------------------------------------
// Seeds

fn sample_data() -> Option<PathBuf> {
    crashd_io::sample_data::locate(&crashd_io::sample_data::manifest_dir(env!("CARGO_MANIFEST_DIR")))
}

/// The files of `dir` ending in `ext`, sorted (none when `dir` is absent).
fn files(dir: &Path, ext: &str) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|d| d.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.to_string_lossy().ends_with(ext)).collect())
        .unwrap_or_default();
    v.sort();
    v
}

/// Up to `max` bytes of a file from `offset` (aligned by the caller), or nothing.
fn read_part(path: &Path, offset: usize, max: usize) -> Option<Vec<u8>> {
    let b = std::fs::read(path).ok()?;
    let start = offset.min(b.len());
    Some(b[start..(start + max).min(b.len())].to_vec())
}

fn read_all(paths: &[PathBuf]) -> Vec<Vec<u8>> {
    paths.iter().filter_map(|p| read_part(p, 0, MAX_LEN)).collect()
}

const LABEL: &str = "Car 0.00 0 1.85 387.63 181.54 423.81 203.12 1.67 1.87 3.69 -16.53 2.39 58.49 1.57\n\
DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10\n";
const PLANE: &str = "# Plane\nWidth 4\nHeight 1\n-7.051729e-03 -9.997791e-01 -1.980151e-02 1.680367e+00\n";
const FOLDERS: [&str; 8] = [
    "21_linear_unusual_hard",
    "03_t-bone_normal_moderate",
    "14_tbone_normal_hard",
    "clean_ex21",
    "clean_ex_07_unusual",
    "clean_ex-3",
    "scenes",
    "26_t_bone_rare_mod",
];

/// Corner arrays (`[n, 8, 3]`, float32 and float64) of the LiDAR boxes of the real labels.
fn npy_seeds(label_files: &[PathBuf], calib_files: &[PathBuf]) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    for (l, c) in label_files.iter().zip(calib_files) {
        let (Ok(objects), Ok(calib)) = (crashd_io::read_label_file(l), crashd_io::read_calib_file(c)) else {
            continue;
        };
        let rig = calib.rig();
        let corners: Vec<[[f64; 3]; 8]> = objects
            .iter()
            .filter(|o| o.class() != crashd_io::Class::DontCare)
            .map(|o| crashd_io::crashd::corners_of(&rig.velo_from_camera_box(&o.camera_box)))
            .collect();
        let flat: Vec<f64> = corners.iter().flatten().flatten().copied().collect();
        for as_f32 in [true, false] {
            out.push(crashd_io::npy::encode_npy_f64(&[corners.len(), 8, 3], &flat, as_f32));
        }
    }
    out
}

/// A CrashD info pickle (this crate's writer) of the real labels' boxes.
fn crashd_pickle_seed(label_files: &[PathBuf], calib_files: &[PathBuf]) -> Option<Vec<u8>> {
    let (objects, calib) = (
        crashd_io::read_label_file(label_files.first()?).ok()?,
        crashd_io::read_calib_file(calib_files.first()?).ok()?,
    );
    let rig = calib.rig();
    let recs: Vec<_> = objects
        .iter()
        .filter(|o| o.class() != crashd_io::Class::DontCare)
        .map(|o| crashd_io::crashd::CrashdRecord::from_box("000001", &rig.velo_from_camera_box(&o.camera_box), 0, 0.0))
        .collect();
    encode_pickle(&crashd_io::crashd::records_to_value(&recs), Path::new(P)).ok()
}

/// A CrashD info pickle of one box, for runs without the sample data.
fn builtin_pickle() -> Vec<u8> {
    let b = vfield_geom::Box3::new([10.0, 1.0, -0.9], [3.9, 1.6, 1.5], 0.3);
    let recs = [crashd_io::crashd::CrashdRecord::from_box("000003", &b, 0, 0.0)];
    encode_pickle(&crashd_io::crashd::records_to_value(&recs), Path::new(P)).unwrap()
}

fn png_header(w: u32, h: u32) -> Vec<u8> {
    let mut png = b"\x89PNG\r\n\x1a\n\0\0\0\x0dIHDR".to_vec();
    png.extend_from_slice(&w.to_be_bytes());
    png.extend_from_slice(&h.to_be_bytes());
    png.extend_from_slice(&[8, 2, 0, 0, 0, 0x12, 0x34, 0x56, 0x78]);
    png
}

fn targets() -> Vec<Target> {
    let root = sample_data();
    let at = |rel: &str| root.as_ref().map(|r| r.join(rel)).unwrap_or_default();
    let label_files = files(&at("kitti-sample/training/label_2"), ".txt");
    let calib_files = files(&at("kitti-sample/training/calib"), ".txt");
    let demo_134 = at("kitti-demo/000134");
    let demo_8 = at("kitti-demo/000008");
    let with = |mut real: Vec<Vec<u8>>, builtin: Vec<Vec<u8>>| {
        real.extend(builtin);
        real
    };

    let mut label_seeds = read_all(&label_files);
    label_seeds.extend(read_all(&[demo_134.join("000134_gt.txt")]));
    let mut calib_seeds = read_all(&calib_files);
    calib_seeds.extend(read_all(&[demo_134.join("000134.txt"), demo_8.join("000008.txt")]));
    let split_seeds = read_all(&files(&at("kitti-sample/ImageSets"), ".txt"));
    // Point clouds: 2 KiB windows at the start and the middle of the real scans (whole scans are 2 MB), the small
    // GT-database clouds whole, and the Waymo frames (6 floats per point).
    let mut bin_seeds = Vec::new();
    for f in files(&at("kitti-sample/training/velodyne"), ".bin").iter().chain(&files(&demo_134, ".bin")) {
        let len = std::fs::metadata(f).map(|m| m.len() as usize).unwrap_or(0);
        bin_seeds.extend(read_part(f, 0, 2048));
        bin_seeds.extend(read_part(f, (len / 2) / 16 * 16, 2048));
    }
    bin_seeds.extend(read_all(&files(&at("kitti-sample/gt_database"), ".bin")));
    bin_seeds.extend(
        files(&at("waymo-kitti-format-sample/training/velodyne"), ".bin").iter().filter_map(|f| read_part(f, 0, 4800)),
    );
    let mut pickle_seeds = read_all(&files(&at("kitti-sample"), ".pkl"));
    pickle_seeds.extend(read_all(&files(&at("waymo-kitti-format-sample"), ".pkl")));
    pickle_seeds.extend(read_all(&[demo_8.join("000008.pkl")]));
    pickle_seeds.extend(crashd_pickle_seed(&label_files, &calib_files));
    // Only the header of an image is read: the first 64 bytes of the real PNGs.
    let png_seeds: Vec<Vec<u8>> = files(&at("kitti-sample/training/image_2"), ".png")
        .iter()
        .chain(&files(&at("waymo-kitti-format-sample/training/image_0"), ".png"))
        .filter_map(|f| read_part(f, 0, 64))
        .collect();

    let nominal = crashd_io::Calib::nominal_kitti().to_kitti_text().into_bytes();
    vec![
        Target { name: "labels", run: labels, seeds: with(label_seeds, vec![LABEL.as_bytes().to_vec()]) },
        Target { name: "calib", run: calib, seeds: with(calib_seeds, vec![nominal]) },
        Target {
            name: "kitti_text",
            run: kitti_text,
            seeds: with(split_seeds, vec![b"000000\n000003\n".to_vec(), PLANE.as_bytes().to_vec()]),
        },
        Target {
            name: "bin",
            run: bin,
            seeds: with(bin_seeds, vec![crashd_io::points::encode_velodyne_bin(&[[1.0, 2.0, -1.7, 0.5]; 12])]),
        },
        Target {
            name: "npy",
            run: npy,
            seeds: with(
                npy_seeds(&label_files, &calib_files),
                vec![crashd_io::npy::encode_npy_f64(&[2, 8, 3], &[1.0; 48], true)],
            ),
        },
        Target { name: "pickle", run: pickle, seeds: with(pickle_seeds, vec![builtin_pickle()]) },
        Target { name: "png", run: png, seeds: with(png_seeds, vec![png_header(1242, 375)]) },
        Target {
            name: "folder_names",
            run: folder_names,
            seeds: FOLDERS.iter().map(|f| f.as_bytes().to_vec()).collect(),
        },
    ]
}

// ---------------------------------------------------------------------------------------------------------------
// Mutator

const INTERESTING_8: [u8; 12] = [0, 1, 0x7f, 0x80, 0xff, b'0', b'-', b'.', b' ', b'\n', b'e', b':'];
const INTERESTING_32: [u32; 12] = [
    0,
    1,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_ffff,
    0x0000_ffff,
    0x7fc0_0000, // f32 NaN
    0x7f80_0000, // f32 +inf
    0xff80_0000, // f32 -inf
    0x4120_0000, // f32 10.0
    0xc1a0_0000, // f32 -20.0
    0x0100_0000,
];
const TOKENS: [&str; 24] = [
    "nan",
    "-nan",
    "inf",
    "-inf",
    "1e309",
    "-1",
    "-0",
    "0",
    "1.5e-7",
    "999999999999999999999",
    "0x10",
    " ",
    "\t",
    "\n",
    "\r\n",
    ":",
    "P2:",
    "R0_rect:",
    "Tr_velo_to_cam:",
    "Car",
    "DontCare",
    "\u{feff}",
    "é",
    "_ex",
];

struct Mutator {
    rng: SplitMix64,
}

impl Mutator {
    fn below(&mut self, n: usize) -> usize {
        self.rng.below(n)
    }

    fn byte(&mut self) -> u8 {
        (self.rng.next_u64() & 0xff) as u8
    }

    /// A mutant of `base`: 1, 2, 4 or 8 stacked edits (a quarter each), `other` a second corpus entry for splicing.
    fn mutate(&mut self, base: &[u8], other: &[u8]) -> Vec<u8> {
        let mut b = base.to_vec();
        let edits = 1 << self.below(4);
        for _ in 0..edits {
            self.edit(&mut b, other);
        }
        b.truncate(MAX_LEN);
        b
    }

    fn edit(&mut self, b: &mut Vec<u8>, other: &[u8]) {
        let len = b.len();
        let pos = self.below(len.max(1));
        match self.below(12) {
            // flip one bit
            0 if len > 0 => b[pos] ^= 1 << self.below(8),
            // a random byte
            1 if len > 0 => b[pos] = self.byte(),
            // an interesting byte
            2 if len > 0 => b[pos] = INTERESTING_8[self.below(INTERESTING_8.len())],
            // an interesting 32-bit word, either byte order
            3 if len >= 4 => {
                let w = INTERESTING_32[self.below(INTERESTING_32.len())];
                let bytes = if self.below(2) == 0 { w.to_le_bytes() } else { w.to_be_bytes() };
                let at = self.below(len - 3);
                b[at..at + 4].copy_from_slice(&bytes);
            }
            // small arithmetic on a byte
            4 if len > 0 => {
                let d = 1 + self.byte() % 16;
                b[pos] = if self.below(2) == 0 { b[pos].wrapping_add(d) } else { b[pos].wrapping_sub(d) };
            }
            // insert random bytes
            5 => {
                let n = 1 + self.below(16);
                let ins: Vec<u8> = (0..n).map(|_| self.byte()).collect();
                b.splice(pos..pos, ins);
            }
            // delete a range
            6 if len > 0 => {
                let n = 1 + self.below((len - pos).min(64));
                b.drain(pos..pos + n);
            }
            // duplicate a chunk somewhere else
            7 if len > 0 => {
                let n = 1 + self.below((len - pos).min(256));
                let chunk = b[pos..pos + n].to_vec();
                let at = self.below(len + 1);
                b.splice(at..at, chunk);
            }
            // overwrite with a chunk of another entry
            8 if !other.is_empty() && len > 0 => {
                let from = self.below(other.len());
                let n = (1 + self.below(64)).min(other.len() - from).min(len - pos);
                b[pos..pos + n].copy_from_slice(&other[from..from + n]);
            }
            // splice: this entry's head, another's tail
            9 if !other.is_empty() => {
                let from = self.below(other.len());
                b.truncate(pos);
                b.extend_from_slice(&other[from..]);
            }
            // an interesting text token, inserted or replacing the whitespace-separated token at pos
            10 => {
                let tok = TOKENS[self.below(TOKENS.len())].as_bytes();
                if self.below(2) == 0 || len == 0 {
                    b.splice(pos..pos, tok.iter().copied());
                } else {
                    let start = b[..pos].iter().rposition(u8::is_ascii_whitespace).map_or(0, |i| i + 1);
                    let end = b[pos..].iter().position(u8::is_ascii_whitespace).map_or(len, |i| pos + i);
                    b.splice(start..end, tok.iter().copied());
                }
            }
            // truncate
            _ => b.truncate(pos),
        }
    }
}

// ---------------------------------------------------------------------------------------------------------------
// Driver

thread_local! {
    static FUZZING: Cell<bool> = const { Cell::new(false) };
}
static PANIC_MESSAGES: Mutex<Vec<String>> = Mutex::new(Vec::new());
static HOOK: Once = Once::new();

/// A panic hook that records panics of fuzzed calls quietly and leaves every other panic to the default hook.
fn install_hook() {
    HOOK.call_once(|| {
        let default = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if FUZZING.with(Cell::get) {
                let at = info.location().map(|l| format!(" at {l}")).unwrap_or_default();
                let msg = info
                    .payload()
                    .downcast_ref::<&str>()
                    .map(|s| (*s).to_string())
                    .or_else(|| info.payload().downcast_ref::<String>().cloned())
                    .unwrap_or_default();
                PANIC_MESSAGES.lock().unwrap_or_else(std::sync::PoisonError::into_inner).push(format!("{msg}{at}"));
            } else {
                default(info);
            }
        }));
    });
}

/// What one target's run found.
#[derive(Debug, Default)]
struct Stats {
    inputs: usize,
    parsed: usize,
    panics: usize,
    bad_errors: usize,
    corpus: usize,
    seconds: f64,
    /// The first failing inputs: (index, input, what went wrong).
    failures: Vec<(usize, Vec<u8>, String)>,
}

fn env_usize(key: &str, default: usize) -> usize {
    std::env::var(key).ok().and_then(|v| v.replace(['_', ','], "").parse().ok()).unwrap_or(default)
}

/// Saves a failing input for replay and describes it.
fn report_failure(target: &str, (n, input, what): &(usize, Vec<u8>, String)) -> String {
    let dir = std::env::temp_dir().join("crashd-io-fuzz");
    let _ = std::fs::create_dir_all(&dir);
    let path = dir.join(format!("{target}-{n}.bin"));
    let _ = std::fs::write(&path, input);
    format!("{target}: input {n} (saved as {}): {what}", path.display())
}

fn fuzz(t: &Target, iters: usize, seed: u64) -> Stats {
    install_hook();
    let mut m =
        Mutator { rng: SplitMix64::new(seed ^ t.name.bytes().fold(0u64, |h, c| h.rotate_left(5) ^ u64::from(c))) };
    let mut corpus: Vec<Vec<u8>> = t.seeds.iter().map(|s| s[..s.len().min(MAX_LEN)].to_vec()).collect();
    let n_seeds = corpus.len();
    let mut st = Stats::default();
    let start = Instant::now();
    for i in 0..iters {
        let base = m.below(corpus.len());
        let other = m.below(corpus.len());
        let input = m.mutate(&corpus[base], &corpus[other]);
        FUZZING.with(|f| f.set(true));
        let r = catch_unwind(AssertUnwindSafe(|| (t.run)(&input)));
        FUZZING.with(|f| f.set(false));
        st.inputs += 1;
        match r {
            Ok(Ok(parsed)) => {
                if parsed {
                    st.parsed += 1;
                    if corpus.len() < n_seeds + MAX_CORPUS && !corpus.contains(&input) {
                        corpus.push(input);
                    }
                }
            }
            Ok(Err(msg)) => {
                st.bad_errors += 1;
                if st.failures.len() < 5 {
                    st.failures.push((i, input, msg));
                }
            }
            Err(_) => {
                st.panics += 1;
                let msg = PANIC_MESSAGES.lock().unwrap_or_else(std::sync::PoisonError::into_inner).pop();
                if st.failures.len() < 5 {
                    st.failures.push((i, input, format!("panicked: {}", msg.unwrap_or_default())));
                }
            }
        }
    }
    st.seconds = start.elapsed().as_secs_f64();
    st.corpus = corpus.len() - n_seeds;
    st
}

fn run_all(default_iters: usize) {
    let iters = env_usize("VFIELD_FUZZ_ITERS", default_iters);
    let seed = env_usize("VFIELD_FUZZ_SEED", 0x5eed) as u64;
    let only = std::env::var("VFIELD_FUZZ_ONLY").unwrap_or_default();
    let real = sample_data().is_some();
    println!(
        "mutation fuzzing: {iters} inputs per parser, seed {seed:#x}, seeds from {}",
        if real { "the real sample files and built-in ones" } else { "built-in files only (no sample data)" }
    );
    println!("| parser | seeds | inputs | parsed | panics | bad errors | new corpus | time (s) | inputs/s |");
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    let total = Instant::now();
    let mut failures = Vec::new();
    for t in targets() {
        if !only.is_empty() && !only.split(',').any(|o| o == t.name) {
            continue;
        }
        assert!(!t.seeds.is_empty(), "{}: no seeds", t.name);
        let st = fuzz(&t, iters, seed);
        println!(
            "| {} | {} | {} | {} | {} | {} | {} | {:.1} | {:.0} |",
            t.name,
            t.seeds.len(),
            st.inputs,
            st.parsed,
            st.panics,
            st.bad_errors,
            st.corpus,
            st.seconds,
            st.inputs as f64 / st.seconds.max(1e-9)
        );
        failures.extend(st.failures.iter().map(|f| report_failure(t.name, f)));
    }
    println!("total: {:.1} s", total.elapsed().as_secs_f64());
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// The short run, on every `cargo test` (CI): 2,000 mutated inputs per parser.
#[test]
fn mutation_fuzz_short() {
    run_all(2_000);
}

/// The long run: 1,000,000 mutated inputs per parser.
#[test]
#[ignore = "long: cargo test --release -p crashd-io --test mutation_fuzz -- --ignored --nocapture"]
fn mutation_fuzz_long() {
    run_all(1_000_000);
}

/// The mutator itself: deterministic, bounded, and it changes its input.
#[test]
fn mutator_is_deterministic_and_bounded() {
    let seed = b"Car 0.00 0 1.85 387.63 181.54 423.81 203.12 1.67 1.87 3.69 -16.53 2.39 58.49 1.57\n".to_vec();
    let run = |s: u64| {
        let mut m = Mutator { rng: SplitMix64::new(s) };
        (0..500).map(|_| m.mutate(&seed, b"P2: 1 2 3")).collect::<Vec<_>>()
    };
    let a = run(7);
    assert_eq!(a, run(7));
    assert_ne!(a, run(8));
    assert!(a.iter().all(|x| x.len() <= MAX_LEN));
    assert!(a.iter().filter(|x| **x != seed).count() > 450);
    // a panic inside a fuzzed call is caught and counted, not printed as a test failure
    let t = Target { name: "panics", run: |b| if b.len() > 3 { panic!("boom") } else { Ok(true) }, seeds: vec![seed] };
    let st = fuzz(&t, 50, 1);
    assert!(st.panics > 0 && st.failures.iter().any(|f| f.2.starts_with("panicked: boom at ")), "{st:?}");
}
