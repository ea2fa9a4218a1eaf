//! Cross-check of the pickle decoder against pickles written by Python + numpy itself (protocols 2 and 4), made by
//! `scripts/crashd_io_numpy_pickles.py` (which installs numpy into target/py-venv-crashd-io). Skipped with a
//! message when python3 or the venv cannot be had.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::process::Command;

use crashd_io::pickle::{ArrayData, Value, read_pickle};

fn arr(v: &Value, key: &str) -> (Vec<usize>, Vec<f64>) {
    v.get(key).and_then(Value::as_f64_array).unwrap_or_else(|| panic!("{key}: {:?}", v.get(key)))
}

#[test]
fn numpy_pickles_written_by_python() {
    let script = crashd_io::sample_data::manifest_dir(env!("CARGO_MANIFEST_DIR"))
        .join("../../scripts/crashd_io_numpy_pickles.py");
    let dir = tempfile::tempdir().unwrap();
    let out = match Command::new("python3").arg(&script).arg(dir.path()).output() {
        Ok(o) => o,
        Err(e) => {
            eprintln!("skipped: python3 not runnable ({e})");
            return;
        }
    };
    if !out.status.success() {
        eprintln!("skipped: the pickle script failed (no numpy available?): {}", String::from_utf8_lossy(&out.stderr));
        return;
    }
    for proto in [2, 4] {
        let v = read_pickle(&dir.path().join(format!("numpy_p{proto}.pkl"))).unwrap();
        let ctx = format!("protocol {proto}");
        assert_eq!(arr(&v, "f8"), (vec![2, 3], vec![0.0, 0.25, 0.5, 0.75, 1.0, 1.25]), "{ctx}");
        assert_eq!(arr(&v, "f4"), (vec![3], vec![1.5, -2.25, f64::from(1e-3f32)]), "{ctx}");
        assert_eq!(arr(&v, "be_f8"), (vec![2], vec![3.0, -1.0]), "{ctx}");
        assert_eq!(arr(&v, "i4"), (vec![2, 2], vec![1.0, -2.0, 3.0, 2_147_483_647.0]), "{ctx}");
        assert_eq!(arr(&v, "i8"), (vec![2], vec![-(2f64.powi(40)), 7.0]), "{ctx}");
        assert_eq!(arr(&v, "u1"), (vec![2], vec![0.0, 255.0]), "{ctx}");
        assert_eq!(arr(&v, "bool"), (vec![3], vec![1.0, 0.0, 1.0]), "{ctx}");
        assert_eq!(arr(&v, "empty"), (vec![0, 7], vec![]), "{ctx}");
        assert_eq!(arr(&v, "fortran_1d"), (vec![3], vec![0.0, 1.0, 2.0]), "{ctx}");
        assert_eq!(v.get("names").unwrap().as_str_vec().unwrap(), ["Car", "Pedestrian", "DontCare"], "{ctx}");
        match v.get("bytes") {
            Some(Value::Array(a)) => assert_eq!(a.data, ArrayData::Str(vec!["ab".into(), "c".into()]), "{ctx}"),
            other => panic!("{ctx}: bytes {other:?}"),
        }
        match v.get("objs") {
            Some(Value::Array(a)) => {
                assert_eq!(a.data, ArrayData::Object(vec![Value::Str("x".into()), Value::Int(1)]), "{ctx}");
            }
            other => panic!("{ctx}: objs {other:?}"),
        }
        assert_eq!(v.get("scalar_f8"), Some(&Value::Float(0.125)), "{ctx}");
        assert_eq!(v.get("scalar_f4"), Some(&Value::Float(-3.5)), "{ctx}");
        assert_eq!(v.get("scalar_i8"), Some(&Value::Int(-(1i64 << 62))), "{ctx}");
        assert_eq!(v.get("scalar_bool"), Some(&Value::Bool(true)), "{ctx}");
        assert_eq!(v.get("scalar_str"), Some(&Value::Str("Cyclist".into())), "{ctx}");
        assert_eq!(v.get("big"), Some(&Value::Int(1_550_083_467_346_370)), "{ctx}");
        let od = v.get("od").unwrap();
        assert_eq!((od.get("b"), od.get("a")), (Some(&Value::Int(2)), Some(&Value::Int(1))), "{ctx}");
        let Some(Value::List(plain)) = v.get("plain") else { panic!("{ctx}: plain") };
        assert_eq!(plain[..4], [Value::None, Value::Bool(true), Value::Float(1.25), Value::Str("é".into())], "{ctx}");
        assert_eq!(plain[4], Value::Bytes(vec![0, 255]), "{ctx}");
        assert_eq!(plain[5], Value::Tuple(vec![Value::Int(1), Value::Int(2)]), "{ctx}");
    }
}
