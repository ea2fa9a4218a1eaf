//! `vfield augment` through the built binary, on simulated frames (with planes and images added) and on the real
//! KITTI sample: originals linked and unchanged, copies with the source's points moved only inside deformed boxes
//! of the bank's class along their rays by at most eps, a manifest that says what moved, the same bytes for any
//! thread count and after an interrupted run, and clear refusals of bad input.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

use common::{fails, vfield};
use crashd_io::{KittiDir, KittiOptions};
use vfield_bank::{BankMeta, FieldBank};
use vfield_geom::{Bins, FieldParams, VectorField, field::Lattice};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A bank of random Car fields (2 groups x 2 variants) at `path`; returns its eps.
fn write_bank(path: &Path) -> f64 {
    let meta = BankMeta::new(FieldParams::default(), Bins::relative_rotation(2), 2, "Car");
    let lattice = Lattice::new(&meta.params).unwrap();
    let fields = (0..4).map(|i| VectorField::random_uniform(&lattice, 0.3, 11 + i)).collect();
    let bank = FieldBank::new(meta, fields).unwrap();
    bank.save(path).unwrap();
    bank.meta().params.eps
}

/// Every file below `root` (hidden ones too), by relative path.
fn tree(root: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(root).unwrap().to_str().unwrap().to_string();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

#[track_caller]
fn same_trees(a: &Path, b: &Path) {
    let (ta, tb) = (tree(a), tree(b));
    assert_eq!(ta.keys().collect::<Vec<_>>(), tb.keys().collect::<Vec<_>>(), "{} vs {}", a.display(), b.display());
    for (k, v) in &ta {
        assert!(v == &tb[k], "{k} differs between {} and {}", a.display(), b.display());
    }
}

fn lines(p: &Path) -> Vec<String> {
    std::fs::read_to_string(p).unwrap().lines().map(str::to_string).collect()
}

fn inode(p: &Path) -> (u64, u64) {
    let m = std::fs::metadata(p).unwrap();
    (m.dev(), m.ino())
}

/// Checks an augmented output against its dataset: the originals (every file of the five frame folders and of
/// ImageSets) unchanged (and hard links of them where `links`), the split files, and every copy against its
/// source. Returns the manifest.
fn check_output(data: &Path, out: &Path, split: &str, copies: usize, eps: f64, links: bool) -> serde_json::Value {
    let folders = ["velodyne", "label_2", "calib", "image_2", "planes"];
    let frame_folders = ["training", "testing"].into_iter().flat_map(|t| folders.map(|f| format!("{t}/{f}")));
    for sub in frame_folders.chain(["ImageSets".to_string()]) {
        let dir = data.join(&sub);
        if !dir.is_dir() {
            continue;
        }
        for e in std::fs::read_dir(&dir).unwrap() {
            let src = e.unwrap().path();
            let dst = out.join(&sub).join(src.file_name().unwrap());
            assert_eq!(std::fs::read(&src).unwrap(), std::fs::read(&dst).unwrap(), "{}", dst.display());
            if links {
                assert_eq!(inode(&src), inode(&dst), "{} is not a link of {}", dst.display(), src.display());
            }
        }
    }
    assert!(!out.join(crashd_io::manifest::SIM_OBJECT_TABLE).exists(), "only the frame folders are mirrored");
    let ids = lines(&data.join(format!("ImageSets/{split}.txt")));
    let new_ids: Vec<String> = (1..=copies).flat_map(|c| ids.iter().map(move |id| format!("{c}{id}"))).collect();
    assert_eq!(lines(&out.join(format!("ImageSets/{split}_vfield.txt"))), new_ids);
    let with: Vec<String> = ids.iter().chain(&new_ids).cloned().collect();
    assert_eq!(lines(&out.join(format!("ImageSets/{split}_with_vfield.txt"))), with);

    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("vfield-augment.json")).unwrap()).unwrap();
    let frames = manifest["frames"].as_array().unwrap();
    assert_eq!(frames.len(), new_ids.len());
    let opts = KittiOptions { read_image_size: false, ..KittiOptions::default() };
    let kitti = KittiDir::open(data, opts).unwrap();
    let (mut moved_total, mut deformed) = (0usize, 0usize);
    for (f, new_id) in frames.iter().zip(&new_ids) {
        assert_eq!(f["id"], new_id.as_str());
        let source = f["source"].as_str().unwrap();
        let copy = f["copy"].as_u64().unwrap() as usize;
        assert_eq!(format!("{copy}{source}"), *new_id);
        for (sub, ext) in [("label_2", "txt"), ("calib", "txt"), ("image_2", "png"), ("planes", "txt")] {
            let src = data.join(format!("training/{sub}/{source}.{ext}"));
            let dst = out.join(format!("training/{sub}/{new_id}.{ext}"));
            if src.exists() {
                assert_eq!(std::fs::read(&src).unwrap(), std::fs::read(&dst).unwrap(), "{}", dst.display());
                if links {
                    assert_eq!(inode(&src), inode(&dst), "{} is not a link of {}", dst.display(), src.display());
                }
            } else {
                assert!(!dst.exists(), "{}", dst.display());
            }
        }
        let orig = kitti.load_id(source).unwrap();
        let new = crashd_io::read_velodyne_bin(&out.join(format!("training/velodyne/{new_id}.bin")), 4).unwrap();
        assert_eq!(new.len(), orig.points.len(), "{new_id}: the copy keeps every point");
        assert_eq!(f["points"].as_u64().unwrap() as usize, new.len());
        let objects = f["objects"].as_array().unwrap();
        let boxes: Vec<vfield_geom::Box3> = objects
            .iter()
            .map(|o| {
                let obj = &orig.objects[o["label_index"].as_u64().unwrap() as usize];
                assert_eq!(obj.class_name, "Car");
                assert_eq!(o["class"], "Car");
                obj.box3.unwrap()
            })
            .collect();
        let (mut moved, mut max_d) = (0usize, 0.0f64);
        for (p, q) in orig.points.iter().zip(&new) {
            assert_eq!(p[3].to_bits(), q[3].to_bits(), "{new_id}: intensity changed");
            if p.map(f32::to_bits) == q.map(f32::to_bits) {
                continue;
            }
            moved += 1;
            let v = vfield_geom::point::xyz_f64(p);
            assert!(boxes.iter().any(|b| b.contains(&v, 0.0)), "{new_id}: a point outside the deformed boxes moved");
            let d = vfield_geom::point::xyz_f64(q) - v;
            let n = d.norm();
            assert!(n <= eps * (1.0 + 1e-5) + 1e-6, "{new_id}: displacement {n} > eps {eps}");
            assert!(v.coords.cross(&d).norm() <= 1e-4 * v.coords.norm(), "{new_id}: not along the ray: {d:?}");
            max_d = max_d.max(n);
        }
        let reported: usize = objects.iter().map(|o| o["points_moved"].as_u64().unwrap() as usize).sum();
        let reported_max = objects.iter().map(|o| o["max_displacement_m"].as_f64().unwrap()).fold(0.0, f64::max);
        assert_eq!(moved, reported, "{new_id}: the manifest's moved points");
        assert!((max_d - reported_max).abs() <= 1e-5, "{new_id}: max displacement {max_d} vs {reported_max}");
        moved_total += moved;
        deformed += objects.len();
    }
    assert!(deformed > 0 && moved_total > 0, "nothing was deformed: the test checks nothing");
    assert_eq!(manifest["totals"]["objects_deformed"].as_u64().unwrap() as usize, deformed);
    assert_eq!(manifest["totals"]["points_moved"].as_u64().unwrap() as usize, moved_total);
    let temp = crashd_io::atomic::find_temp_files(out, 6);
    assert!(temp.is_empty(), "temporary files left: {temp:?}");
    manifest
}

#[test]
fn augment_links_deforms_resumes_and_refuses() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let data = dir.join("data");
    vfield(&["sim", "kitti", "--frames", "8", "--seed", "3", "--out", s(&data), "--quiet"]);
    let ids = lines(&data.join("ImageSets/train.txt"));
    // Planes and images, which the simulator does not write, must be linked for the copies too.
    for id in &ids {
        std::fs::create_dir_all(data.join("training/planes")).unwrap();
        std::fs::create_dir_all(data.join("training/image_2")).unwrap();
        std::fs::write(data.join(format!("training/planes/{id}.txt")), "# Plane\nWidth 4\nHeight 1\n0 -1 0 1.65\n")
            .unwrap();
        std::fs::write(data.join(format!("training/image_2/{id}.png")), format!("image of {id}")).unwrap();
    }
    // A testing/ folder is mirrored too (OpenPCDet's and mmdet3d's info scripts read the test split).
    for sub in ["velodyne", "calib"] {
        std::fs::create_dir_all(data.join("testing").join(sub)).unwrap();
        let ext = if sub == "velodyne" { "bin" } else { "txt" };
        let name = format!("{}.{ext}", ids[0]);
        std::fs::copy(data.join("training").join(sub).join(&name), data.join("testing").join(sub).join(&name)).unwrap();
    }
    std::fs::write(data.join("ImageSets/test.txt"), format!("{}\n", ids[0])).unwrap();
    let bank = dir.join("bank.safetensors");
    let eps = write_bank(&bank);
    let augment = |out: &Path, extra: &[&str]| -> Vec<String> {
        let mut args: Vec<String> = ["augment", "--bank", s(&bank), "--data", s(&data), "--out", s(out), "--quiet"]
            .into_iter()
            .map(String::from)
            .collect();
        args.extend(extra.iter().map(|x| x.to_string()));
        args
    };
    let run = |out: &Path, extra: &[&str]| {
        let args = augment(out, extra);
        vfield(&args.iter().map(String::as_str).collect::<Vec<_>>())
    };
    let refused = |out: &Path, extra: &[&str]| {
        let args = augment(out, extra);
        fails(&args.iter().map(String::as_str).collect::<Vec<_>>())
    };

    let one = dir.join("one");
    let text = run(&one, &["--copies", "2", "--jobs", "1"]);
    assert!(text.contains("wrote 8 new frames (0 done by an earlier run)"), "{text}");
    let manifest = check_output(&data, &one, "train", 2, eps, true);
    assert_eq!(manifest["options"]["copies"], 2);
    assert_eq!(manifest["bank"]["class"], "Car");
    assert_eq!(manifest["bank"]["sha256"].as_str().unwrap().len(), 64);
    assert!(manifest["frames"][0]["objects"].is_array());
    let run_manifest = std::fs::read_to_string(one.join("vfield-manifest.json")).unwrap();
    assert!(run_manifest.contains("\"finished\": true"), "{run_manifest}");
    assert!(run_manifest.contains("\"tool\": \"vfield-augment\""), "{run_manifest}");

    // Two threads: the same bytes, every file.
    let two = dir.join("two");
    run(&two, &["--copies", "2", "--jobs", "2"]);
    same_trees(&one, &two);

    // An interrupted run (what SIGKILL leaves: a temp file, a .bin without its record, neither, no final
    // manifest) resumes to the same bytes; a rerun of a finished run changes nothing.
    let last = ids.last().unwrap();
    std::fs::remove_file(one.join(format!(".vfield-augment/records/1{}.json", ids[0]))).unwrap();
    std::fs::remove_file(one.join(format!("training/velodyne/2{}.bin", ids[1]))).unwrap();
    std::fs::remove_file(one.join(format!(".vfield-augment/records/2{last}.json"))).unwrap();
    std::fs::remove_file(one.join(format!("training/velodyne/2{last}.bin"))).unwrap();
    std::fs::remove_file(one.join(format!("training/label_2/2{last}.txt"))).unwrap();
    std::fs::remove_file(one.join("vfield-augment.json")).unwrap();
    std::fs::write(one.join(format!("training/velodyne/.2{last}.bin.tmp.4242.7")), b"half").unwrap();
    let text = run(&one, &["--copies", "2"]);
    assert!(text.contains("wrote 8 new frames (5 done by an earlier run)"), "{text}");
    assert!(text.contains("removed 1 temporary file(s)"), "{text}");
    same_trees(&one, &two);
    let text = run(&one, &["--copies", "2"]);
    assert!(text.contains("(8 done by an earlier run)"), "{text}");
    same_trees(&one, &two);

    // A real SIGKILL during a run: the rerun finishes it. Copy c of a frame has the same bytes whatever --copies
    // says (its seed is that of (seed, c, id)), so copies 1 and 2 must equal the uninterrupted run's.
    let killed = dir.join("killed");
    let args = augment(&killed, &["--copies", "6", "--jobs", "2"]);
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_vfield"))
        .args(&args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let records = |d: &Path| {
        std::fs::read_dir(d.join(".vfield-augment/records"))
            .map(|r| r.filter(|e| e.as_ref().unwrap().file_name().to_str().unwrap().ends_with(".json")).count())
            .unwrap_or(0)
    };
    let started = std::time::Instant::now();
    while records(&killed) < 3 && child.try_wait().unwrap().is_none() && started.elapsed().as_secs() < 120 {
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    let exited_first = child.try_wait().unwrap().is_some();
    child.kill().unwrap_or(());
    child.wait().unwrap();
    let at_kill = records(&killed);
    let text = run(&killed, &["--copies", "6"]);
    assert!(text.contains("wrote 24 new frames"), "{text}");
    if exited_first {
        println!("note: the run finished before it could be killed ({at_kill} records)");
    } else {
        println!("killed with {at_kill} of 24 records written");
        assert!(text.contains(&format!("({at_kill} done by an earlier run)")), "killed at {at_kill}: {text}");
    }
    check_output(&data, &killed, "train", 6, eps, true);
    for id in &ids {
        for c in 1..=2 {
            for p in [format!("training/velodyne/{c}{id}.bin"), format!(".vfield-augment/records/{c}{id}.json")] {
                assert!(std::fs::read(killed.join(&p)).unwrap() == std::fs::read(two.join(&p)).unwrap(), "{p}");
            }
        }
    }

    // Other options on a rerun are refused, naming the option; nothing is touched.
    let e = refused(&one, &["--copies", "2", "--seed", "1"]);
    assert!(e.contains("other options") && e.contains("seed: 1 now, 0 before"), "{e}");
    let e = refused(&one, &["--copies", "3"]);
    assert!(e.contains("copies: 3 now, 2 before"), "{e}");
    let e = refused(&one, &["--copies", "2", "--fraction", "0.5"]);
    assert!(e.contains("objects: fraction 0.5 now, one before"), "{e}");
    // So is a changed split (replaced by rename: OUT's train.txt is a link of the original, edited it would change
    // both).
    let split = data.join("ImageSets/train.txt");
    let kept = dir.join("train.txt.orig");
    std::fs::rename(&split, &kept).unwrap();
    std::fs::write(&split, ids[..2].join("\n")).unwrap();
    let e = refused(&one, &["--copies", "2"]);
    assert!(e.contains("split_ids_sha256: "), "{e}");
    std::fs::rename(&kept, &split).unwrap();
    same_trees(&one, &two);

    // A corrupt .bin: a clean error naming it; the frames done before it stay, and a rerun after the fix
    // finishes with the bytes of an uninterrupted run.
    let bin = data.join(format!("training/velodyne/{last}.bin"));
    let aside = dir.join("aside.bin");
    std::fs::rename(&bin, &aside).unwrap();
    std::fs::write(&bin, [0u8; 17]).unwrap();
    let three = dir.join("three");
    let e = refused(&three, &["--copies", "2", "--jobs", "1"]);
    assert!(e.contains(&format!("{last}.bin")) && e.contains("rerun the same command"), "{e}");
    assert!(!three.join("vfield-augment.json").exists());
    for id in &ids[..ids.len() - 1] {
        for c in 1..=2 {
            let p = format!("training/velodyne/{c}{id}.bin");
            assert_eq!(std::fs::read(three.join(&p)).unwrap(), std::fs::read(two.join(&p)).unwrap(), "{p}");
        }
    }
    assert!(!three.join(format!("training/velodyne/1{last}.bin")).exists());
    std::fs::rename(&aside, &bin).unwrap();
    run(&three, &["--copies", "2"]);
    same_trees(&three, &two);

    // One object per frame by default; --fraction 1 deforms every Car with a point in its box, and nothing else.
    let all = dir.join("all");
    run(&all, &["--fraction", "1"]);
    let m = check_output(&data, &all, "train", 1, eps, true);
    let kitti = KittiDir::open(&data, KittiOptions { read_image_size: false, ..KittiOptions::default() }).unwrap();
    for f in m["frames"].as_array().unwrap() {
        let frame = kitti.load_id(f["source"].as_str().unwrap()).unwrap();
        let want: BTreeSet<usize> = (0..frame.objects.len())
            .filter(|&i| {
                let o = &frame.objects[i];
                o.class_name == "Car"
                    && o.box3
                        .is_some_and(|b| frame.points.iter().any(|p| b.contains(&vfield_geom::point::xyz_f64(p), 0.0)))
            })
            .collect();
        let got: BTreeSet<usize> =
            f["objects"].as_array().unwrap().iter().map(|o| o["label_index"].as_u64().unwrap() as usize).collect();
        assert_eq!(got, want, "{}", f["id"]);
    }
    for f in manifest["frames"].as_array().unwrap() {
        assert!(f["objects"].as_array().unwrap().len() <= 1, "one object per frame: {f}");
    }

    // Bad input.
    let inside = data.join("augmented");
    let e = refused(&inside, &[]);
    assert!(e.contains("inside --data"), "{e}");
    assert!(!inside.exists());
    let e = refused(&data, &[]);
    assert!(e.contains("the same folder as --data"), "{e}");
    let e = refused(&dir.join("x"), &["--copies", "0"]);
    assert!(e.contains("at least 1 copies"), "{e}");
    let e = refused(&dir.join("x"), &["--fraction", "1.5"]);
    assert!(e.contains("not within [0, 1]"), "{e}");
    let junk = dir.join("junk");
    std::fs::create_dir_all(&junk).unwrap();
    std::fs::write(junk.join("notes.txt"), "mine").unwrap();
    let e = refused(&junk, &[]);
    assert!(e.contains("not empty and holds no vfield augment run"), "{e}");
    assert_eq!(std::fs::read_to_string(junk.join("notes.txt")).unwrap(), "mine");
    std::fs::write(dir.join("bad.safetensors"), b"not a bank").unwrap();
    let bad_bank = dir.join("bad.safetensors");
    let e = fails(&["augment", "--bank", s(&bad_bank), "--data", s(&data), "--out", s(&dir.join("y"))]);
    assert!(e.contains("bad.safetensors"), "{e}");
    std::fs::write(data.join("ImageSets/odd.txt"), "000001\nabc\n").unwrap();
    let e = refused(&dir.join("z"), &["--split", "odd"]);
    assert!(e.contains("odd.txt:2") && e.contains("not all digits"), "{e}");
    let e = refused(&dir.join("z"), &["--split", "nosuch"]);
    assert!(e.contains("nosuch.txt"), "{e}");
    assert!(!dir.join("x").exists() && !dir.join("y").exists() && !dir.join("z").exists());
}

fn sample_data() -> Option<PathBuf> {
    let root = std::env::var_os("VFIELD_SAMPLE_DATA").map(PathBuf::from).unwrap_or_else(|| {
        crashd_io::sample_data::manifest_dir(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data")
    });
    let p = root.join("kitti-sample");
    p.join("ImageSets/train.txt").is_file().then_some(p)
}

/// Real KITTI frames (images, DontCare, trucks and cyclists beside the cars): only cars move, the images are
/// linked, and the dataset's info pickles and GT database are not carried over (they would be stale).
#[test]
fn augment_real_kitti_sample() {
    let Some(data) = sample_data() else {
        println!("skipped: the KITTI sample (kitti-sample/) is not in ../shared/data or $VFIELD_SAMPLE_DATA");
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let bank = tmp.path().join("bank.safetensors");
    let eps = write_bank(&bank);
    let out = tmp.path().join("out");
    let args = ["augment", "--bank", s(&bank), "--data", s(&data), "--out", s(&out), "--fraction", "1", "--quiet"];
    let text = vfield(&args);
    assert!(text.contains("wrote 6 new frames"), "{text}");
    // Links where the file system and its link protection allow (the sample may be another user's, elsewhere).
    let links = {
        let (d, o) =
            (std::fs::metadata(data.join("training/velodyne/000000.bin")).unwrap(), tmp.path().metadata().unwrap());
        d.dev() == o.dev() && d.uid() == o.uid()
    };
    let m = check_output(&data, &out, "train", 1, eps, links);
    assert!(m["totals"]["objects_deformed"].as_u64().unwrap() >= 5, "{}", m["totals"]);
    assert!(out.join("training/image_2/1000001.png").is_file());
    assert!(!out.join("kitti_infos_train.pkl").exists() && !out.join("gt_database").exists());
}
