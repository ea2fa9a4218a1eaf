//! What a careless user does (one defect at a time in a copy of a simulated KITTI set): training never runs on
//! nothing, the loaders' warnings reach the user, and the run refuses to resume on other data.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::path::Path;
use std::process::Command;

use common::{fails, tiny_config, vfield};

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let dst = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &dst);
        } else {
            std::fs::copy(e.path(), dst).unwrap();
        }
    }
}

#[test]
fn training_never_runs_on_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    vfield(&["sim", "kitti", "--frames", "4", "--seed", "9", "--out", data.to_str().unwrap()]);
    let cfg = tiny_config(tmp.path(), 1);
    let ids = std::fs::read_to_string(data.join("ImageSets/train.txt")).unwrap();
    let first = ids.lines().next().unwrap().to_string();
    let train = |d: &Path, out: &str, extra: &[&str]| -> Vec<String> {
        let out = tmp.path().join(out);
        let mut args: Vec<String> = ["train", "--config", cfg.to_str().unwrap(), "--data", d.to_str().unwrap()]
            .into_iter()
            .chain(["--quiet", "--out", out.to_str().unwrap()])
            .map(String::from)
            .collect();
        args.extend(extra.iter().map(|s| s.to_string()));
        args
    };
    let run_fail = |args: Vec<String>| fails(&args.iter().map(String::as_str).collect::<Vec<_>>());

    // label_2/ missing: refused, naming the folder; allowed with --allow-unlabelled, with a warning.
    let no_labels = tmp.path().join("no_labels");
    copy_dir(&data, &no_labels);
    std::fs::remove_dir_all(no_labels.join("training/label_2")).unwrap();
    let e = run_fail(train(&no_labels, "r1", &[]));
    assert!(e.contains("label_2/ is missing altogether"), "{e}");
    let args = train(&no_labels, "r2", &["--allow-unlabelled"]);
    let out = vfield(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(out.contains("missing label file"), "{out}");

    // calib/ missing: refused.
    let no_calib = tmp.path().join("no_calib");
    copy_dir(&data, &no_calib);
    std::fs::remove_dir_all(no_calib.join("training/calib")).unwrap();
    let e = run_fail(train(&no_calib, "r3", &[]));
    assert!(e.contains("calibration file"), "{e}");

    // A label path that is a directory, a dangling link, a link loop: refused even with --allow-unlabelled.
    for (name, make) in [
        ("dir", Box::new(|p: &Path| std::fs::create_dir(p).unwrap()) as Box<dyn Fn(&Path)>),
        ("dangling", Box::new(|p: &Path| std::os::unix::fs::symlink("/nonexistent/label.txt", p).unwrap())),
        ("loop", Box::new(|p: &Path| std::os::unix::fs::symlink(p, p).unwrap())),
    ] {
        let bad = tmp.path().join(format!("bad_{name}"));
        copy_dir(&data, &bad);
        let label = bad.join("training/label_2").join(format!("{first}.txt"));
        std::fs::remove_file(&label).unwrap();
        make(&label);
        let e = run_fail(train(&bad, &format!("r_{name}"), &["--allow-unlabelled"]));
        assert!(e.contains("label file (this path is"), "{name}: {e}");
    }

    // `vfield inspect` says that label_2/ is missing.
    let out =
        Command::new(env!("CARGO_BIN_EXE_vfield")).args(["inspect", no_labels.to_str().unwrap()]).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("missing label file"), "{text}");

    // A finished run on other data is refused, naming the data it trained on.
    let r = train(&data, "r_ok", &[]);
    vfield(&r.iter().map(String::as_str).collect::<Vec<_>>());
    let other = tmp.path().join("other");
    copy_dir(&data, &other);
    let split = other.join("ImageSets/train.txt");
    let fewer: Vec<&str> = ids.lines().skip(1).collect();
    std::fs::write(&split, fewer.join("\n") + "\n").unwrap();
    let e = run_fail(train(&other, "r_ok", &["--resume"]));
    assert!(e.contains("refusing to resume on other data"), "{e}");
}
