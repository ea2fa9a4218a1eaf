//! Opt-in: the cross-check against the Python KITTI evaluator (`scripts/crosscheck_eval.py --quick`), which
//! creates its own venv (numpy, numba, mmdet3d from PyPI) and takes a few minutes. Runs when
//! `VFIELD_CROSSCHECK_PYTHON=1`; otherwise it says why it skipped.

use std::process::Command;

#[test]
fn every_ap_matches_the_python_evaluator() {
    if std::env::var_os("VFIELD_CROSSCHECK_PYTHON").is_none_or(|v| v != "1") {
        eprintln!("skipped: set VFIELD_CROSSCHECK_PYTHON=1 to run scripts/crosscheck_eval.py --quick (needs PyPI)");
        return;
    }
    let root = crashd_io::sample_data::manifest_dir(env!("CARGO_MANIFEST_DIR")).join("../..");
    let status = Command::new("python3")
        .arg(root.join("scripts/crosscheck_eval.py"))
        .arg("--quick")
        .current_dir(&root)
        .status()
        .expect("python3 runs");
    assert!(status.success(), "scripts/crosscheck_eval.py --quick failed; see its output above");
}
