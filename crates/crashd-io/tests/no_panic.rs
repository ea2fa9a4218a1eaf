//! Arbitrary bytes into every parser never panic (and errors always name the file). Two inputs per parser:
//! raw random bytes, and valid files with random byte edits and truncation (which reach deeper code).
//! 12 properties x 1,000 cases = 12,000 cases (each runs every parser), about a second in the dev profile.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;

use crashd_io::pickle::{Value, encode_pickle, parse_pickle};
use proptest::prelude::*;

const P: &str = "fuzz.input";

fn cfg() -> ProptestConfig {
    ProptestConfig { cases: 1000, failure_persistence: None, ..ProptestConfig::default() }
}

fn check<T>(r: Result<T, crashd_io::IoError>) {
    if let Err(e) = r {
        assert!(e.to_string().starts_with(P), "{e}");
    }
}

fn all_parsers(bytes: &[u8]) {
    let p = Path::new(P);
    let text = String::from_utf8_lossy(bytes);
    check(crashd_io::parse_labels(&text, p));
    check(crashd_io::parse_calib(&text, p));
    check(crashd_io::kitti::parse_split(&text, p));
    check(crashd_io::kitti::parse_plane(&text, p));
    check(crashd_io::manifest::Manifest::parse(&text, p));
    for w in [3, 4, 5, 6] {
        let opts = crashd_io::BinOptions { point_width: w, ..crashd_io::BinOptions::default() };
        check(crashd_io::parse_points(bytes, p, &opts));
    }
    check(crashd_io::npy::parse_npy(bytes, p).and_then(|a| crashd_io::npy::corners_from_npy(&a, p)));
    check(crashd_io::png::parse_png_size(bytes, p));
    if let Ok(v) = parse_pickle(bytes, p) {
        check(crashd_io::infos::infos_from_value(&v, p));
        check(crashd_io::crashd::records_from_value(&v, p));
        // whatever decodes can be written again
        check(encode_pickle(&v, p));
    }
}

fn mutate(base: Vec<u8>, edits: Vec<(usize, u8)>, cut: usize) -> Vec<u8> {
    let mut b = base;
    for (i, v) in edits {
        if !b.is_empty() {
            let n = b.len();
            b[i % n] = v;
        }
    }
    let keep = b.len().saturating_sub(cut % 8);
    b.truncate(keep);
    b
}

fn sample_pickle() -> Vec<u8> {
    let s = |x: &str| Value::Str(x.to_string());
    let v = Value::List(vec![Value::Dict(vec![
        (s("frame"), Value::Int(3)),
        (s("type"), s("car")),
        (s("location"), Value::List(vec![Value::Float(10.0), Value::Float(1.0), Value::Float(-1.7)])),
        (s("dimensions"), Value::List(vec![Value::Float(1.5), Value::Float(1.6), Value::Float(3.9)])),
        (s("rotation_y"), Value::Float(0.3)),
        (s("occluded"), Value::Int(0)),
        (s("truncated"), Value::Float(0.0)),
    ])]);
    encode_pickle(&v, Path::new("x")).unwrap()
}

// Protocol-4 numpy array pickle as numpy writes it (an `np.zeros(2, 'f8')`-like array), hand-assembled.
fn numpy_pickle() -> Vec<u8> {
    let mut b = vec![0x80, 4, 0x95, 0, 0, 0, 0, 0, 0, 0, 0];
    let su = |b: &mut Vec<u8>, s: &str| {
        b.push(0x8c);
        b.push(s.len() as u8);
        b.extend_from_slice(s.as_bytes());
    };
    su(&mut b, "numpy.core.multiarray");
    su(&mut b, "_reconstruct");
    b.push(0x93);
    su(&mut b, "numpy");
    su(&mut b, "ndarray");
    b.extend_from_slice(&[0x93, 0x94, b'K', 0, 0x85, b'C', 1, b'b', 0x87, b'R', b'(', b'K', 1, b'K', 2, 0x85]);
    su(&mut b, "numpy");
    su(&mut b, "dtype");
    b.push(0x93);
    su(&mut b, "f8");
    b.extend_from_slice(&[0x89, 0x88, 0x87, b'R', b'(', b'K', 3]);
    su(&mut b, "<");
    b.extend_from_slice(&[
        b'N', b'N', b'N', b'J', 0xff, 0xff, 0xff, 0xff, b'J', 0xff, 0xff, 0xff, 0xff, b'K', 0, b't', b'b', 0x89,
    ]);
    b.extend_from_slice(&[b'C', 16]);
    b.extend_from_slice(&1.5f64.to_le_bytes());
    b.extend_from_slice(&(-2.0f64).to_le_bytes());
    b.extend_from_slice(b"tb.");
    b
}

#[test]
fn numpy_pickle_fixture_decodes() {
    let v = parse_pickle(&numpy_pickle(), Path::new("x")).unwrap();
    assert_eq!(v.as_f64_array(), Some((vec![2], vec![1.5, -2.0])));
}

const LABEL: &str = "Car 0.00 0 1.85 387.63 181.54 423.81 203.12 1.67 1.87 3.69 -16.53 2.39 58.49 1.57\nDontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10\n";

proptest! {
    #![proptest_config(cfg())]

    #[test]
    fn random_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        all_parsers(&bytes);
    }

    #[test]
    fn random_text(text in "[ -~\n\t]{0,300}") {
        all_parsers(text.as_bytes());
    }

    #[test]
    fn random_label_like(fields in proptest::collection::vec("(-?[0-9]{1,4}(\\.[0-9]{0,3})?(e-?[0-9])?|nan|inf|Car|x)", 0..20)) {
        all_parsers(fields.join(" ").as_bytes());
    }

    #[test]
    fn edited_label(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..6), cut in any::<usize>()) {
        all_parsers(&mutate(LABEL.as_bytes().to_vec(), edits, cut));
    }

    #[test]
    fn edited_calib(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..6), cut in any::<usize>()) {
        all_parsers(&mutate(crashd_io::Calib::nominal_kitti().to_kitti_text().into_bytes(), edits, cut));
    }

    #[test]
    fn edited_pickle(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..6), cut in any::<usize>()) {
        all_parsers(&mutate(sample_pickle(), edits, cut));
    }

    #[test]
    fn edited_numpy_pickle(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..6), cut in any::<usize>()) {
        all_parsers(&mutate(numpy_pickle(), edits, cut));
    }

    #[test]
    fn edited_manifest(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..6), cut in any::<usize>()) {
        let m = crashd_io::manifest::Manifest {
            tool: "vfield-sim".into(),
            version: "0.1.0".into(),
            command: "vfield sim kitti --frames 2".into(),
            options: [("kind".to_string(), "kitti \u{e9}\"".to_string())].into_iter().collect(),
            frames: 2,
            folders: [("training/velodyne".to_string(), 2)].into_iter().collect(),
            finished: true,
        };
        all_parsers(&mutate(m.to_json().into_bytes(), edits, cut));
    }

    #[test]
    fn edited_npy(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..6), cut in any::<usize>()) {
        let npy = crashd_io::npy::encode_npy_f64(&[2, 8, 3], &[1.0; 48], true);
        all_parsers(&mutate(npy, edits, cut));
    }

    #[test]
    fn edited_bin(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..6), cut in any::<usize>()) {
        let bin = crashd_io::points::encode_velodyne_bin(&[[1.0, 2.0, 3.0, 0.5]; 12]);
        all_parsers(&mutate(bin, edits, cut));
    }

    #[test]
    fn edited_png(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..4), cut in any::<usize>()) {
        let mut png = b"\x89PNG\r\n\x1a\n\0\0\0\x0dIHDR".to_vec();
        png.extend_from_slice(&1242u32.to_be_bytes());
        png.extend_from_slice(&375u32.to_be_bytes());
        all_parsers(&mutate(png, edits, cut));
    }

    #[test]
    fn pickle_opcode_soup(ops in proptest::collection::vec(prop_oneof![
        Just(b"(".to_vec()), Just(b"]".to_vec()), Just(b"}".to_vec()), Just(b")".to_vec()), Just(b"e".to_vec()),
        Just(b"a".to_vec()), Just(b"s".to_vec()), Just(b"u".to_vec()), Just(b"t".to_vec()), Just(b"0".to_vec()),
        Just(b"2".to_vec()), Just(b"1".to_vec()), Just(b"b".to_vec()), Just(b"R".to_vec()), Just(vec![0x94]),
        Just(vec![0x85]), Just(vec![0x86]), Just(b"N".to_vec()), Just(b"K\x01".to_vec()), Just(b"h\x00".to_vec()),
        Just(b"h\x01".to_vec()), Just(b"q\x00".to_vec()), Just(b"\x8c\x01a".to_vec()), Just(b"C\x02ab".to_vec()),
        Just(b"c_codecs\nencode\n".to_vec()), Just(b"cnumpy\ndtype\n".to_vec()),
        Just(b"cnumpy.core.multiarray\nscalar\n".to_vec()), Just(b"cnumpy\nndarray\n".to_vec()),
        Just(b"cnumpy.core.multiarray\n_reconstruct\n".to_vec()), Just(b"\x8c\x02f8".to_vec()),
    ], 0..40)) {
        let mut b = vec![0x80, 2];
        for op in ops {
            b.extend(op);
        }
        b.push(b'.');
        all_parsers(&b);
    }
}
