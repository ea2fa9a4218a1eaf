//! The Python snippet of docs/BANK.md, run as it is on a bank in a virtual environment with the `safetensors`
//! package: it must print the shapes and metadata this crate wrote. Skipped, with the reason printed, when Python or
//! the package index is not available.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

use vfield_bank::{BankMeta, FieldBank};
use vfield_geom::field::Lattice;
use vfield_geom::{Bins, FieldParams, VectorField};

fn snippet() -> String {
    // The runtime directory first: a test binary reused from a clone at another path has that path built in
    // (crashd_io::sample_data::manifest_dir says why).
    let dir = std::env::var_os("CARGO_MANIFEST_DIR").map_or_else(|| env!("CARGO_MANIFEST_DIR").into(), PathBuf::from);
    let doc = std::fs::read_to_string(dir.join("../../docs/BANK.md")).unwrap();
    let body = doc.split("<!-- python-snippet: begin -->").nth(1).unwrap();
    let body = body.split("<!-- python-snippet: end -->").next().unwrap();
    body.trim().trim_start_matches("```python").trim_end_matches("```").trim().to_string()
}

/// A virtual environment with `safetensors` and `numpy`, cached in the target directory; `Err` says why not.
fn venv() -> Result<std::path::PathBuf, String> {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("bank-venv");
    let py = dir.join("bin/python");
    if py.exists() && Command::new(&py).args(["-c", "import safetensors, numpy"]).status().is_ok_and(|s| s.success()) {
        return Ok(py);
    }
    let ok = |c: &mut Command| {
        c.output().map_err(|e| e.to_string()).and_then(|o| {
            if o.status.success() { Ok(()) } else { Err(String::from_utf8_lossy(&o.stderr).into_owned()) }
        })
    };
    ok(Command::new("python3").args(["-m", "venv", dir.to_str().unwrap()]))
        .map_err(|e| format!("no python3 venv: {e}"))?;
    ok(Command::new(&py).args(["-m", "pip", "install", "-q", "--disable-pip-version-check", "safetensors", "numpy"]))
        .map_err(|e| format!("pip could not install safetensors and numpy (is the package index reachable?): {e}"))?;
    Ok(py)
}

#[test]
fn the_documented_python_snippet_reads_a_bank() {
    let py = match venv() {
        Ok(p) => p,
        Err(why) => {
            println!("skipped: {why}");
            return;
        }
    };
    let meta = BankMeta::new(FieldParams::default(), Bins::relative_rotation(3), 2, "Car");
    let lattice = Lattice::new(&meta.params).unwrap();
    let fields = (0..6).map(|i| VectorField::random_uniform(&lattice, 0.3, i)).collect();
    let bank = FieldBank::new(meta, fields).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bank.safetensors");
    bank.save(&path).unwrap();
    let script = dir.path().join("snippet.py");
    std::fs::write(&script, snippet()).unwrap();
    let out = Command::new(&py).arg(&script).arg(&path).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("'fields': (3, 2, 1656, 3)"), "{text}");
    assert!(text.contains("'roots': (1656, 3)"), "{text}");
    assert!(text.contains(" 3 2 ["), "{text}");
    // The edges Python reads are the ones written, bit for bit (Python's float parsing is correctly rounded).
    let edges: Vec<String> = bank.meta().bins.edges.iter().map(|e| format!("{e:?}")).collect();
    assert!(text.contains(&edges.join(", ")), "{text} vs {edges:?}");
}
