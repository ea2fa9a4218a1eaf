//! End-to-end tests of `vfield eval` through the built binary: KITTI-format directories in, the JSON schema, the
//! Markdown, PNG and per-frame outputs, missing prediction files, malformed lines, and the real sample labels.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test helpers outside #[test] fns

use std::path::{Path, PathBuf};
use std::process::Command;

fn vfield() -> Command {
    Command::new(env!("CARGO_BIN_EXE_vfield"))
}

fn write(dir: &Path, name: &str, text: &str) {
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(dir.join(name), text).unwrap();
}

/// A KITTI label line of a car at depth `z` with a 2D box of the given height.
fn car(x: f64, z: f64, height_px: f64, score: Option<f64>) -> String {
    let u = 600.0 + 40.0 * x;
    let mut s = format!(
        "Car 0.00 0 0.10 {u:.2} 150.00 {:.2} {:.2} 1.50 1.60 3.90 {x:.2} 1.65 {z:.2} 0.10",
        u + 80.0,
        150.0 + height_px
    );
    if let Some(sc) = score {
        s.push_str(&format!(" {sc:.4}"));
    }
    s
}

fn setup(tmp: &Path) -> (PathBuf, PathBuf) {
    let (gt, pred) = (tmp.join("label_2"), tmp.join("pred"));
    // Frame 000000: two cars, both found (one slightly off). Frame 000001: one car, its prediction file is
    // missing. Frame 000002: a car and a DontCare region, a false positive far away.
    write(&gt, "000000.txt", &format!("{}\n{}\n", car(0.0, 15.0, 60.0, None), car(5.0, 25.0, 45.0, None)));
    write(&pred, "000000.txt", &format!("{}\n{}\n", car(0.05, 15.0, 60.0, Some(0.9)), car(5.0, 25.1, 45.0, Some(0.8))));
    write(&gt, "000001.txt", &format!("{}\n", car(-3.0, 30.0, 40.0, None)));
    write(
        &gt,
        "000002.txt",
        &format!(
            "{}\nDontCare -1 -1 -10 10.00 10.00 50.00 50.00 -1 -1 -1 -1000 -1000 -1000 -10\n",
            car(2.0, 12.0, 70.0, None)
        ),
    );
    write(
        &pred,
        "000002.txt",
        &format!("{}\n{}\n", car(2.0, 12.05, 70.0, Some(0.7)), car(-10.0, 50.0, 30.0, Some(0.3))),
    );
    (gt, pred)
}

#[test]
fn evaluates_writes_every_output_and_reports_missing_predictions() {
    let tmp = tempfile::tempdir().unwrap();
    let (gt, pred) = setup(tmp.path());
    let (json, plots, md, per_frame) =
        (tmp.path().join("m.json"), tmp.path().join("plots"), tmp.path().join("r.md"), tmp.path().join("pf.jsonl"));
    let out = vfield()
        .args(["eval", "--gt"])
        .arg(&gt)
        .arg("--pred")
        .arg(&pred)
        .args(["--classes", "Car", "--iou", "Car=0.7", "--json"])
        .arg(&json)
        .arg("--plots")
        .arg(&plots)
        .arg("--markdown")
        .arg(&md)
        .arg("--per-frame")
        .arg(&per_frame)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stdout.contains("AP R40") && stdout.contains("AP R11"), "{stdout}");
    assert!(stdout.contains("1 without a prediction file"), "{stdout}");
    assert!(stderr.contains("1 of 3 frames have no prediction file"), "{stderr}");

    // The JSON schema, exactly: frames + metrics rows with these seven keys.
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let obj = v.as_object().unwrap();
    assert_eq!(obj.keys().collect::<Vec<_>>(), ["frames", "metrics"]);
    assert_eq!(v["frames"], 3);
    let rows = v["metrics"].as_array().unwrap();
    assert!(!rows.is_empty());
    let mut schema = ["class", "metric", "iou", "difficulty", "ap_r40", "ap_r11", "num_gt"];
    schema.sort_unstable();
    for r in rows {
        let keys: Vec<&String> = r.as_object().unwrap().keys().collect(); // serde_json's map is sorted
        assert_eq!(keys, schema);
    }
    // ...and the file writes them in the documented order.
    let text = std::fs::read_to_string(&json).unwrap();
    let first = &text[text.find("\"class\"").unwrap()..];
    let pos: Vec<usize> =
        ["\"class\"", "\"metric\"", "\"iou\"", "\"difficulty\"", "\"ap_r40\"", "\"ap_r11\"", "\"num_gt\""]
            .iter()
            .map(|k| first.find(k).unwrap())
            .collect();
    assert!(pos.windows(2).all(|w| w[0] < w[1]), "{pos:?}");
    let find = |m: &str, d: &str| rows.iter().find(|r| r["metric"] == m && r["difficulty"] == d).unwrap();
    // Moderate: all four cars count (heights 40..70 > 25, occlusion 0); three are found, thresholds 0.9, 0.8, 0.7
    // with precision 1 at each -> R11 = 1/11 (sample 0; samples 4.. are beyond the 3 thresholds), R40 = 2/40.
    let m3d = find("3d", "moderate");
    assert_eq!(m3d["num_gt"], 4);
    assert!((m3d["ap_r40"].as_f64().unwrap() - 5.0).abs() < 1e-9, "{m3d}");
    assert!((m3d["ap_r11"].as_f64().unwrap() - 100.0 / 11.0).abs() < 1e-9, "{m3d}");
    assert_eq!(m3d["iou"], 0.7);
    // Easy: only 40 px+ ... the 40 px car is out (`<=`), the 45 px one is in: 3 count.
    assert_eq!(find("3d", "easy")["num_gt"], 3);
    for d in ["all", "0-20m", "20-40m", "40m+"] {
        let _ = find("bev", d);
    }

    let report = std::fs::read_to_string(&md).unwrap();
    assert!(report.contains("TP / FP / FN"), "{report}");
    let pngs: Vec<_> = std::fs::read_dir(&plots).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert!(pngs.iter().any(|p| p == "car_3d_pr.png"), "{pngs:?}");
    let head = std::fs::read(plots.join("car_3d_pr.png")).unwrap();
    assert_eq!(&head[..8], b"\x89PNG\r\n\x1a\n");
    // Per-frame lists: frame 000001 has one FN, frame 000002 one TP and one FP.
    let lines = std::fs::read_to_string(&per_frame).unwrap();
    let f1: serde_json::Value =
        serde_json::from_str(lines.lines().find(|l| l.contains("\"000001\"")).unwrap()).unwrap();
    assert_eq!(f1["fn"], serde_json::json!([0]));
    let f2: serde_json::Value =
        serde_json::from_str(lines.lines().find(|l| l.contains("\"000002\"")).unwrap()).unwrap();
    assert_eq!(f2["tp"].as_array().unwrap().len(), 1);
    assert_eq!(f2["fp"].as_array().unwrap().len(), 1);
}

#[test]
fn split_file_and_group_breakdown_and_asr() {
    let tmp = tempfile::tempdir().unwrap();
    let (gt, pred) = setup(tmp.path());
    write(tmp.path(), "split.txt", "000000\n000002\n");
    write(tmp.path(), "groups.txt", "000000 normal/clean\n000002 normal/crash\n");
    // "Deformed" predictions: frame 000000 loses its first car.
    let deformed = tmp.path().join("pred_deformed");
    write(&deformed, "000000.txt", &format!("{}\n", car(5.0, 25.1, 45.0, Some(0.8))));
    write(&deformed, "000002.txt", &format!("{}\n", car(2.0, 12.05, 70.0, Some(0.7))));
    let out = vfield()
        .args(["eval", "--gt"])
        .arg(&gt)
        .arg("--pred")
        .arg(&pred)
        .arg("--split")
        .arg(tmp.path().join("split.txt"))
        .arg("--groups")
        .arg(tmp.path().join("groups.txt"))
        .arg("--asr-pred")
        .arg(&deformed)
        .args(["--classes", "Car"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("2 frames, 0 without a prediction file"), "{stdout}");
    assert!(stdout.contains("normal clean") && stdout.contains("| normal/crash | 1 |"), "{stdout}");
    // 3 cars found on clean input, 1 lost: ASR 33.33 %, printed with its definition.
    assert!(stdout.contains("ASR = 33.33%: of the 3 ground-truth Car objects found on clean input"), "{stdout}");
    assert!(stdout.contains("3D IoU > 0.7 and score > 0.1"), "{stdout}");
}

#[test]
fn box_errors_report_matched_pairs_and_oracle_rows() {
    let tmp = tempfile::tempdir().unwrap();
    let (gt, pred) = setup(tmp.path());
    let out = vfield()
        .args(["eval", "--gt"])
        .arg(&gt)
        .arg("--pred")
        .arg(&pred)
        .args(["--classes", "Car", "--box-errors", "--box-errors-json"])
        .arg(tmp.path().join("errors.json"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // Three of the four cars have a prediction within 1 m (the fourth has no prediction file; the far false
    // positive matches nothing). The predictions differ from the ground truth only in x / depth.
    assert!(stdout.contains("(3 of 4 ground-truth boxes matched"), "{stdout}");
    assert!(stdout.contains("| length | +0.000 | 0.000 | 0.000 |"), "{stdout}");
    assert!(stdout.contains("| bottom | +0.000 | 0.000 | 0.000 |"), "{stdout}");
    // Depth errors 0, 0.1, 0.05 m: median 0.05, all along the ray (up to the cars' small lateral offsets).
    let along = stdout.lines().find(|l| l.starts_with("| along the ray |")).unwrap();
    let median: f64 = along.split('|').nth(3).unwrap().trim().parse().unwrap();
    assert!((median - 0.05).abs() < 0.01, "{along}");
    for row in ["| as predicted |", "| vertical (bottom, height) |", "| length (near face kept) |"] {
        assert!(stdout.contains(row), "{row} missing: {stdout}");
    }
    // The JSON holds the same numbers, unrounded.
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(tmp.path().join("errors.json")).unwrap()).unwrap();
    assert_eq!((json["match"]["max_center_m"].as_f64(), json["match"]["min_score"].as_f64()), (Some(1.0), Some(0.3)));
    let car = &json["classes"][0];
    assert_eq!((car["errors"]["class"].as_str(), car["errors"]["matched"].as_u64()), (Some("Car"), Some(3)));
    assert_eq!(car["errors"]["gt"].as_u64(), Some(4));
    let stat = |name: &str| car["errors"]["stats"].as_array().unwrap().iter().find(|s| s["name"] == name).cloned();
    let along_json = stat("along the ray").unwrap()["median_abs"].as_f64().unwrap();
    assert!((along_json - median).abs() < 5e-4, "{along_json} vs the table's {median}");
    assert_eq!(stat("length").unwrap()["median_abs"].as_f64(), Some(0.0));
    // The spread of the depth errors 0, 0.1, 0.05 m (sample std 0.05), in the JSON and the table's last column.
    let std_json = stat("along the ray").unwrap()["std"].as_f64().unwrap();
    assert!((std_json - 0.05).abs() < 0.01, "{std_json}");
    let std_table: f64 = along.split('|').nth(5).unwrap().trim().parse().unwrap();
    assert!((std_json - std_table).abs() < 5e-4, "{along}");
    let oracles: Vec<&str> =
        car["oracles"].as_array().unwrap().iter().map(|o| o["oracles"].as_str().unwrap()).collect();
    assert_eq!(oracles.first(), Some(&"as predicted"));
    assert!(oracles.contains(&"vertical (bottom, height)"), "{oracles:?}");
    let predicted = stdout.lines().find(|l| l.starts_with("| as predicted |")).unwrap();
    let ap3d: f64 = predicted.split('|').nth(3).unwrap().trim().parse().unwrap();
    assert!((car["oracles"][0]["box3d_r40"].as_f64().unwrap() - ap3d).abs() < 0.006, "{predicted}");
}

#[test]
fn malformed_line_is_an_error_naming_file_and_line() {
    let tmp = tempfile::tempdir().unwrap();
    let (gt, pred) = setup(tmp.path());
    write(&pred, "000000.txt", &format!("{}\nCar 0.0 0 0.1 1 2 3\n", car(0.0, 15.0, 60.0, Some(0.9))));
    let out = vfield().args(["eval", "--gt"]).arg(&gt).arg("--pred").arg(&pred).output().unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("000000.txt:2"), "{stderr}");
    // A split naming a frame without ground truth is an error naming split:line.
    write(tmp.path(), "split.txt", "000000\n000009\n");
    let out = vfield()
        .args(["eval", "--gt"])
        .arg(&gt)
        .arg("--pred")
        .arg(&pred)
        .arg("--split")
        .arg(tmp.path().join("split.txt"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("split.txt:2") && stderr.contains("000009"), "{stderr}");
}

#[test]
fn real_sample_labels_against_themselves() {
    let Some(data) = crashd_io::sample_data::locate(&crashd_io::sample_data::manifest_dir(env!("CARGO_MANIFEST_DIR")))
    else {
        return;
    };
    let labels = data.join("kitti-sample/training/label_2");
    if !labels.is_dir() {
        eprintln!("skipped: no sample data at {}", labels.display());
        return;
    }
    // Predictions = the labels with score 1 (DontCare dropped): identical boxes, IoU 1 for ours, so every
    // counted object is a TP and nothing is a FP.
    let tmp = tempfile::tempdir().unwrap();
    let pred = tmp.path().join("pred");
    for e in std::fs::read_dir(&labels).unwrap() {
        let p = e.unwrap().path();
        let text = std::fs::read_to_string(&p).unwrap();
        let lines: Vec<String> = text
            .lines()
            .filter(|l| !l.starts_with("DontCare") && !l.trim().is_empty())
            .map(|l| format!("{l} 1.0"))
            .collect();
        write(&pred, p.file_name().unwrap().to_str().unwrap(), &(lines.join("\n") + "\n"));
    }
    let pf = tmp.path().join("pf.jsonl");
    let out = vfield()
        .args(["eval", "--gt"])
        .arg(&labels)
        .arg("--pred")
        .arg(&pred)
        .args(["--classes", "Car,Pedestrian,Cyclist", "--quiet", "--per-frame"])
        .arg(&pf)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for l in std::fs::read_to_string(&pf).unwrap().lines() {
        let v: serde_json::Value = serde_json::from_str(l).unwrap();
        assert_eq!(v["fp"], serde_json::json!([]), "{l}");
        assert_eq!(v["fn"], serde_json::json!([]), "{l}");
        for tp in v["tp"].as_array().unwrap() {
            assert!((tp[2].as_f64().unwrap() - 1.0).abs() < 1e-12, "{l}");
        }
    }
}

/// A second detector's predictions in `dir/worse`: `pred`'s, missing frame 000000's second car.
fn worse_detector(dir: &Path, pred: &Path) -> std::path::PathBuf {
    let worse = dir.join("worse");
    for id in ["000000", "000002"] {
        let text = std::fs::read_to_string(pred.join(format!("{id}.txt"))).unwrap();
        let keep: Vec<&str> = if id == "000000" { text.lines().take(1).collect() } else { text.lines().collect() };
        write(&worse, &format!("{id}.txt"), &(keep.join("\n") + "\n"));
    }
    worse
}

/// `--bootstrap N` adds each AP's interval (Markdown and the JSON's `bootstrap`); `--compare DIR` a second
/// detector's intervals and its paired difference; `--compare` alone is refused.
#[test]
fn bootstrap_intervals_and_paired_differences() {
    let tmp = tempfile::tempdir().unwrap();
    let (gt, pred) = setup(tmp.path());
    let worse = worse_detector(tmp.path(), &pred);
    let json = tmp.path().join("m.json");
    let run = |extra: &[&str]| {
        vfield()
            .args(["eval", "--gt"])
            .arg(&gt)
            .arg("--pred")
            .arg(&pred)
            .args(["--classes", "Car"])
            .args(extra)
            .output()
            .unwrap()
    };
    let worse_s = worse.to_str().unwrap();
    let json_s = json.to_str().unwrap();
    let groups = tmp.path().join("groups.txt");
    std::fs::write(&groups, "000000 near\n000001 near\n000002 far\n").unwrap();
    let groups_s = groups.to_str().unwrap();
    let out = run(&["--bootstrap", "200", "--bootstrap-seed", "3", "--compare", worse_s, "--json", json_s]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("95 % bootstrap intervals") && stdout.contains("Paired differences"), "{stdout}");
    // Per group, each group's own frames resampled.
    let out = run(&["--bootstrap", "50", "--compare", worse_s, "--groups", groups_s]);
    let grouped = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(grouped.contains("Per group: Car 3d AP R40, moderate"), "{grouped}");
    assert!(grouped.contains("| near | 2 |") && grouped.contains("| far | 1 |"), "{grouped}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(v["metrics"].as_array().is_some_and(|m| !m.is_empty()), "the flat rows stay");
    let b = &v["bootstrap"];
    assert_eq!(b["spec"]["resamples"], 200);
    assert_eq!(b["frames"], 3);
    assert_eq!(b["sets"].as_array().unwrap().len(), 2);
    let diffs = b["differences"][0].as_array().unwrap();
    let row = diffs.iter().find(|r| r["metric"] == "3d" && r["difficulty"] == "all").unwrap();
    assert!(row["ap_r40"].as_f64().unwrap() <= 0.0, "{row}");
    let (lo, hi) = (row["ap_r40_ci"]["lo"].as_f64().unwrap(), row["ap_r40_ci"]["hi"].as_f64().unwrap());
    assert!(lo <= hi, "{row}");
    // Same seed, same file.
    let first = std::fs::read(&json).unwrap();
    assert!(
        run(&["--bootstrap", "200", "--bootstrap-seed", "3", "--compare", worse_s, "--json", json_s]).status.success()
    );
    assert_eq!(std::fs::read(&json).unwrap(), first);
    let refused = run(&["--compare", worse_s]);
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("--compare needs --bootstrap"));
}

/// `--pair BASE OTHER` (one pair per seed): the mean over pairs of OTHER minus BASE with its paired interval,
/// on all frames and per group, in the Markdown and `--pairs-json`; one pair gives `--compare`'s difference, a
/// pair of a set with itself adds 0 to the sum (so two pairs halve it); refused without `--bootstrap` or with a
/// lone path.
#[test]
fn pairs_average_paired_differences_over_seeds() {
    let tmp = tempfile::tempdir().unwrap();
    let (gt, pred) = setup(tmp.path());
    let worse = worse_detector(tmp.path(), &pred);
    let groups = tmp.path().join("groups.txt");
    std::fs::write(&groups, "000000 near\n000001 near\n000002 far\n").unwrap();
    let run = |extra: &[&str]| {
        vfield()
            .args(["eval", "--gt"])
            .arg(&gt)
            .arg("--pred")
            .arg(&pred)
            .args(["--classes", "Car", "--metrics", "3d", "--bootstrap", "100", "--bootstrap-seed", "2"])
            .args(extra)
            .output()
            .unwrap()
    };
    let (p, w) = (pred.to_str().unwrap(), worse.to_str().unwrap());
    let (cmp_json, one_json, two_json) =
        (tmp.path().join("c.json"), tmp.path().join("one.json"), tmp.path().join("two.json"));
    let s = |x: &std::path::Path| x.to_str().unwrap().to_string();
    let g = s(&groups);
    assert!(run(&["--compare", w, "--json", &s(&cmp_json)]).status.success());
    let out = run(&["--pair", p, w, "--pairs-json", &s(&one_json), "--groups", &g]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("**Paired differences** (mean over 1 pairs"), "{stdout}");
    assert!(stdout.contains("| near | Car | 3d |") && stdout.contains("| far | Car | 3d |"), "{stdout}");
    let out = run(&["--pair", p, w, "--pair", p, p, "--pairs-json", &s(&two_json), "--groups", &g]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let read = |path: &std::path::Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
    };
    let (c, one, two) = (read(&cmp_json), read(&one_json), read(&two_json));
    let at = |rows: &serde_json::Value, field: &str| -> f64 {
        let r = rows.as_array().unwrap().iter().find(|r| r["difficulty"] == "all").unwrap();
        r[field].as_f64().unwrap_or_else(|| r["ap_r40_ci"][field].as_f64().unwrap())
    };
    let d = at(&c["bootstrap"]["differences"][0], "ap_r40");
    assert!(d < 0.0, "the worse detector loses AP: {d}");
    assert_eq!(at(&one["all"]["rows"], "ap_r40"), d);
    assert_eq!(at(&one["all"]["rows"], "lo"), at(&c["bootstrap"]["differences"][0], "lo"));
    assert!((at(&two["all"]["rows"], "ap_r40") - d / 2.0).abs() < 1e-9, "{two}");
    assert_eq!(two["all"]["pairs"], 2);
    assert_eq!(two["pairs"].as_array().unwrap().len(), 2);
    assert_eq!(one["groups"]["near"]["frames"], 2);
    assert_eq!(one["groups"]["far"]["frames"], 1);
    let refused =
        vfield().args(["eval", "--gt"]).arg(&gt).arg("--pred").arg(&pred).args(["--pair", p, w]).output().unwrap();
    assert!(String::from_utf8_lossy(&refused.stderr).contains("--pair needs --bootstrap"), "{refused:?}");
    let lone = run(&["--pair", p]);
    assert!(!lone.status.success());
}
