//! `cargo xtask ci-regress`: the smoke benchmark (`vfield bench kitti --profile smoke`, seed 0, deterministic)
//! compared with the committed expectations `tests/expected/ci_regress.json`: every Car 3D / BEV AP R40 of the
//! table's columns, every ASR and every row's last training loss. Each number has a tolerance of twice its
//! seed-to-seed standard deviation, measured by `--update` over `--seeds K` runs (seeds 0..K; the expected value
//! is seed 0's, which a deterministic run reproduces), with a floor for numbers that do not move across seeds.
//! A missing number or one outside its tolerance fails the task with a table of what moved and by how much.
//! The expectations also record the SIMD level they were computed at; a run at that level also reports how many
//! numbers it reproduced bit for bit (information: the tolerances alone decide). `--exact` makes that the check:
//! for a CI on machines of one SIMD level, any number that is not the expectations' to the bit fails, and so does
//! a run at another level or with no recorded level (its bytes may differ by design).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde_json::{Value, json};

use crate::Vfield;

const EXPECTED: &str = "tests/expected/ci_regress.json";

/// The key of a record, and whether the check covers it.
fn key(r: &Value) -> Option<String> {
    let s = |k: &str| r[k].as_str().unwrap_or_default().to_string();
    let (domain, group, metric, difficulty) = (s("domain"), s("group"), s("metric"), s("difficulty"));
    let covered = match metric.as_str() {
        "asr" | "train_loss" => true,
        "3d" | "bev" => match domain.as_str() {
            "kitti" => ["easy", "moderate", "hard"].contains(&difficulty.as_str()),
            "waymo" => difficulty == "visible",
            "crashd" => difficulty == "visible" && group.matches('/').count() == 1,
            _ => false,
        },
        _ => false,
    };
    covered.then(|| format!("{}|{domain}|{group}|{metric}|{}|{difficulty}", s("row"), r["iou"]))
}

/// The covered numbers of a run folder, per seed: key -> values in seed order.
fn numbers(dir: &Path) -> Result<BTreeMap<String, BTreeMap<u64, f64>>> {
    let path = dir.join("metrics.json");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let recs: Vec<Value> = serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let mut out: BTreeMap<String, BTreeMap<u64, f64>> = BTreeMap::new();
    for r in &recs {
        if let (Some(k), Some(seed), Some(v)) = (key(r), r["seed"].as_u64(), r["ap_r40"].as_f64()) {
            out.entry(k).or_default().insert(seed, v);
        }
    }
    Ok(out)
}

/// The tolerance floor of a number that did not move across seeds: 0.05 points of AP or ASR; 1e-4 relative for a
/// loss (float rounding of another build).
fn floor(key: &str, value: f64) -> f64 {
    if key.contains("|train_loss|") { 1e-4 * value.abs().max(1.0) } else { 0.05 }
}

/// The task's options.
#[derive(Debug, Default, PartialEq)]
struct Options {
    update: bool,
    seeds: u64,
    bin: Option<PathBuf>,
    out: Option<PathBuf>,
    exact: bool,
}

fn options(extra: &[String]) -> Result<Options> {
    let mut o = Options { seeds: 3, ..Options::default() };
    let mut it = extra.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--update" => o.update = true,
            "--exact" => o.exact = true,
            "--seeds" => o.seeds = it.next().context("--seeds needs a number")?.parse().context("--seeds")?,
            "--vfield" => o.bin = Some(PathBuf::from(it.next().context("--vfield needs a path")?)),
            "--out" => o.out = Some(PathBuf::from(it.next().context("--out needs a directory")?)),
            other => bail!(
                "unknown ci-regress option `{other}` (known: --update, --seeds K, --exact, --vfield BIN, --out DIR)"
            ),
        }
    }
    if o.seeds < 2 && o.update {
        bail!("--update needs --seeds K with K >= 2 (the tolerances are the seed-to-seed spread)");
    }
    if o.exact && o.update {
        bail!("--exact checks expectations and --update writes them: give one");
    }
    Ok(o)
}

/// The numbers of `records` (the expectations) that `got` misses or moves beyond their tolerance, and their table.
fn compare(records: &[Value], got: &BTreeMap<String, BTreeMap<u64, f64>>) -> (usize, String) {
    let mut table =
        String::from("| number | expected | got | difference | tolerance | |\n|---|---:|---:|---:|---:|---|\n");
    let mut moved = 0;
    for r in records {
        let key = r["key"].as_str().unwrap_or_default();
        let (exp, tol) = (r["expected"].as_f64().unwrap_or(f64::NAN), r["tolerance"].as_f64().unwrap_or(0.0));
        match got.get(key).and_then(|v| v.get(&0)) {
            Some(v) if (v - exp).abs() <= tol => {}
            Some(v) => {
                moved += 1;
                table.push_str(&format!("| {key} | {exp:.4} | {v:.4} | {:+.4} | {tol:.4} | MOVED |\n", v - exp));
            }
            None => {
                moved += 1;
                table.push_str(&format!("| {key} | {exp:.4} | - | - | {tol:.4} | MISSING |\n"));
            }
        }
    }
    (moved, table)
}

/// The SIMD level the smoke run's detector ran at (its standard training's done marker), when recorded.
fn simd_level(dir: &Path) -> Option<String> {
    let text = std::fs::read_to_string(dir.join("jobs/train-standard-s0/done.json")).ok()?;
    serde_json::from_str::<Value>(&text).ok()?["simd"].as_str().map(str::to_string)
}

/// The expectations that seed 0 reproduces bit for bit, the keys of those it does not (with the difference),
/// and the keys of those it has no number for (or that have no expected number).
type Identical = (usize, Vec<(String, f64)>, Vec<String>);

fn identical(records: &[Value], got: &BTreeMap<String, BTreeMap<u64, f64>>) -> Identical {
    let mut same = 0;
    let mut other = Vec::new();
    let mut missing = Vec::new();
    for r in records {
        let key = r["key"].as_str().unwrap_or_default();
        match (r["expected"].as_f64(), got.get(key).and_then(|v| v.get(&0))) {
            (Some(e), Some(v)) if e.to_bits() == v.to_bits() => same += 1,
            (Some(e), Some(v)) => other.push((key.to_string(), v - e)),
            _ => missing.push(key.to_string()),
        }
    }
    (same, other, missing)
}

/// What the expectations' SIMD level says about this run: at the same level the smoke run is deterministic to
/// the bit (docs/ARCHITECTURE.md, "Determinism"), so a number that moved within its tolerance still moved; at
/// another level every number may differ in its last digits. Information beside the check, which the
/// tolerances decide.
fn level_note(
    expected: Option<&str>,
    here: Option<&str>,
    records: &[Value],
    got: &BTreeMap<String, BTreeMap<u64, f64>>,
) -> String {
    match (expected, here) {
        (Some(e), Some(h)) if e == h => {
            let (same, other, _) = identical(records, got);
            let mut s = format!(
                "ci-regress: at the expectations' SIMD level ({h}): {same} of {} numbers bit for bit",
                records.len()
            );
            if !other.is_empty() {
                let shown: Vec<String> = other.iter().take(5).map(|(k, d)| format!("{k} ({d:+.3e})")).collect();
                s.push_str(&format!(
                    "; {} moved within their tolerances, so the computation changed: {}{}",
                    other.len(),
                    shown.join(", "),
                    if other.len() > 5 { ", ..." } else { "" }
                ));
            }
            s
        }
        (Some(e), Some(h)) => format!(
            "ci-regress: the expectations were written at SIMD level {e}, this run ran at {h}: its bytes differ \
             by design, and the seeds' tolerances decide"
        ),
        _ => "ci-regress: no SIMD level recorded with the expectations or the run; the tolerances decide".into(),
    }
}

/// `--exact`: at the expectations' SIMD level every number must be the expectation's to the bit; at another level,
/// or where a level is not recorded, the run cannot be held to the bit and fails saying so.
fn exact_check(
    expected: Option<&str>,
    here: Option<&str>,
    records: &[Value],
    got: &BTreeMap<String, BTreeMap<u64, f64>>,
) -> Result<()> {
    let (Some(e), Some(h)) = (expected, here) else {
        bail!(
            "ci-regress --exact: a SIMD level is not recorded (the expectations': {}; this run's: {}), so the \
             run cannot be held to the expectations' bytes; rewrite them with this binary (`cargo xtask \
             ci-regress --update --seeds 3`)",
            expected.unwrap_or("none"),
            here.unwrap_or("none")
        );
    };
    if e != h {
        bail!(
            "ci-regress --exact: the expectations were written at SIMD level {e} and this run ran at {h}, whose \
             bytes differ by design; run on a machine of level {e}, rewrite the expectations at {h} with \
             `--update`, or check without --exact (the seeds' tolerances)"
        );
    }
    let (_, other, missing) = identical(records, got);
    if other.is_empty() && missing.is_empty() {
        return Ok(());
    }
    let mut table = String::from("| number | difference |\n|---|---:|\n");
    for (k, d) in &other {
        table.push_str(&format!("| {k} | {d:+.3e} |\n"));
    }
    for k in &missing {
        table.push_str(&format!("| {k} | MISSING |\n"));
    }
    print!("{table}");
    bail!(
        "ci-regress --exact: {} of {} numbers are not the expectations' bytes ({} moved, {} missing) at \
         SIMD level {h}",
        other.len() + missing.len(),
        records.len(),
        other.len(),
        missing.len()
    )
}

pub(crate) fn ci_regress(extra: &[String]) -> Result<()> {
    let root = crate::root()?;
    let Options { update, seeds, bin, out, exact } = options(extra)?;
    let vf = match bin {
        Some(b) => Vfield::at(&root, b),
        None => Vfield::build(&root)?,
    };
    let k = if update { seeds } else { 1 };
    let out = out.unwrap_or_else(|| root.join(format!("target/ci-regress/seeds{k}")));
    // A fresh run every time: a folder of an earlier run would be reused job by job, whatever the binary.
    if out.exists() {
        std::fs::remove_dir_all(&out).with_context(|| format!("emptying {}", out.display()))?;
    }
    let s = out.to_string_lossy().into_owned();
    vf.run(
        "smoke benchmark",
        &["bench", "kitti", "--profile", "smoke", "--seeds", &k.to_string(), "--out", &s, "--quiet"],
    )?;
    let got = numbers(&out)?;
    let expected_path = root.join(EXPECTED);
    if update {
        let mut records = Vec::new();
        for (key, by_seed) in &got {
            let vals: Vec<f64> = by_seed.values().copied().collect();
            let n = vals.len() as f64;
            let mean = vals.iter().sum::<f64>() / n;
            let std = if vals.len() > 1 {
                (vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
            } else {
                0.0
            };
            let Some(first) = by_seed.get(&0) else { continue };
            records.push(json!({
                "key": key, "expected": first, "tolerance": (2.0 * std).max(floor(key, *first)),
                "seed_std": std, "seeds": vals.len(),
            }));
        }
        let doc = json!({
            "about": "cargo xtask ci-regress: smoke-profile numbers of seed 0 and their tolerances (2 x the std \
                      over seeds 0..K, with a floor); key = row|domain|group|metric|iou|difficulty. Rewrite with \
                      `cargo xtask ci-regress --update --seeds 3`.",
            "seeds": seeds,
            "simd": simd_level(&out),
            "records": records,
        });
        if let Some(dir) = expected_path.parent() {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        std::fs::write(&expected_path, serde_json::to_string_pretty(&doc)? + "\n")
            .with_context(|| format!("writing {}", expected_path.display()))?;
        println!(
            "ci-regress: {} expectations from {seeds} seeds written to {}",
            records.len(),
            expected_path.display()
        );
        return Ok(());
    }
    let text =
        std::fs::read_to_string(&expected_path).with_context(|| format!("reading {}", expected_path.display()))?;
    let doc: Value = serde_json::from_str(&text).with_context(|| format!("parsing {}", expected_path.display()))?;
    let records = doc["records"].as_array().context("the expectations have no `records`")?;
    let (moved, table) = compare(records, &got);
    let here = simd_level(&out);
    println!("{}", level_note(doc["simd"].as_str(), here.as_deref(), records, &got));
    if exact {
        exact_check(doc["simd"].as_str(), here.as_deref(), records, &got)?;
    }
    let new: Vec<&String> = got.keys().filter(|k| !records.iter().any(|r| r["key"] == k.as_str())).collect();
    if moved > 0 {
        print!("{table}");
        bail!(
            "ci-regress: {moved} of {} numbers moved beyond their tolerance or are missing (if the change is \
             intended: `cargo xtask ci-regress --update --seeds 3` and commit {EXPECTED})",
            records.len()
        );
    }
    println!(
        "ci-regress: all {} numbers within their tolerances{}",
        records.len(),
        if new.is_empty() { String::new() } else { format!(" ({} new numbers have no expectation yet)", new.len()) }
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_check_covers_the_table_and_not_the_fine_groups() {
        let r = |domain: &str, group: &str, metric: &str, difficulty: &str| json!({"row": "vfield", "domain": domain, "group": group, "metric": metric, "iou": 0.7, "difficulty": difficulty});
        assert!(key(&r("kitti", "", "3d", "moderate")).is_some());
        assert!(key(&r("kitti", "", "3d", "0-20m")).is_none());
        assert!(key(&r("crashd", "normal/crash", "3d", "visible")).is_some());
        assert!(key(&r("crashd", "normal/linear/hard/crash", "3d", "visible")).is_none());
        assert!(key(&r("kitti", "", "asr", "")).is_some());
        assert!(key(&r("kitti", "", "aos", "moderate")).is_none());
        assert!((floor("a|kitti||train_loss|0.0|", 3.0) - 3e-4).abs() < 1e-12);
        assert!((floor("a|kitti||3d|0.7|moderate", 3.0) - 0.05).abs() < 1e-12);
    }

    #[test]
    fn at_the_expectations_simd_level_a_number_that_moved_at_all_is_named() {
        let records = vec![json!({"key": "a", "expected": 2.5}), json!({"key": "b", "expected": 1.0})];
        let got = |b: f64| -> BTreeMap<String, BTreeMap<u64, f64>> {
            [("a", 2.5), ("b", b)].into_iter().map(|(k, v)| (k.to_string(), BTreeMap::from([(0, v)]))).collect()
        };
        assert_eq!(identical(&records, &got(1.0)), (2, vec![], vec![]));
        let note = level_note(Some("x86_64 V4"), Some("x86_64 V4"), &records, &got(1.0 + 1e-12));
        assert!(note.contains("1 of 2 numbers bit for bit; 1 moved within their tolerances"), "{note}");
        assert!(note.contains("b (+1.000e-12)"), "{note}");
        let note = level_note(Some("x86_64 V3"), Some("x86_64 V4"), &records, &got(1.0));
        assert!(note.contains("written at SIMD level x86_64 V3, this run ran at x86_64 V4"), "{note}");
        assert!(level_note(None, Some("x86_64 V4"), &records, &got(1.0)).contains("no SIMD level recorded"));
        // xtask keeps to anyhow and serde_json: a folder of its own under the system's temporary directory.
        let dir = std::env::temp_dir().join(format!("vfield-xtask-regress-{}", std::process::id()));
        assert_eq!(simd_level(&dir), None);
        let job = dir.join("jobs/train-standard-s0");
        std::fs::create_dir_all(&job).unwrap();
        std::fs::write(job.join("done.json"), r#"{"job": "train-standard-s0", "simd": "x86_64 V3"}"#).unwrap();
        assert_eq!(simd_level(&dir).as_deref(), Some("x86_64 V3"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn exact_fails_on_any_moved_bit_and_on_another_or_unknown_level() {
        let records = vec![json!({"key": "a", "expected": 2.5}), json!({"key": "b", "expected": 1.0})];
        let got = |pairs: &[(&str, f64)]| -> BTreeMap<String, BTreeMap<u64, f64>> {
            pairs.iter().map(|(k, v)| (k.to_string(), BTreeMap::from([(0, *v)]))).collect()
        };
        let v4 = Some("x86_64 V4");
        assert!(exact_check(v4, v4, &records, &got(&[("a", 2.5), ("b", 1.0)])).is_ok());
        let e = exact_check(v4, v4, &records, &got(&[("a", 2.5), ("b", 1.0 + 1e-15)])).unwrap_err().to_string();
        assert!(e.contains("1 of 2 numbers are not the expectations' bytes (1 moved, 0 missing)"), "{e}");
        let e = exact_check(v4, v4, &records, &got(&[("a", 2.5)])).unwrap_err().to_string();
        assert!(e.contains("(0 moved, 1 missing)"), "{e}");
        let e = exact_check(Some("x86_64 V3"), v4, &records, &got(&[("a", 2.5), ("b", 1.0)])).unwrap_err().to_string();
        assert!(e.contains("written at SIMD level x86_64 V3 and this run ran at x86_64 V4"), "{e}");
        assert!(exact_check(None, v4, &records, &got(&[("a", 2.5), ("b", 1.0)])).is_err());
        let o = options(&["--exact".to_string()]).unwrap();
        assert_eq!(o, Options { seeds: 3, exact: true, ..Options::default() });
        assert!(options(&["--exact".to_string(), "--update".to_string()]).is_err());
    }

    #[test]
    fn a_moved_or_missing_number_fails_and_is_tabled() {
        let records = vec![
            json!({"key": "a", "expected": 10.0, "tolerance": 0.5}),
            json!({"key": "b", "expected": 1.0, "tolerance": 0.1}),
            json!({"key": "c", "expected": 2.0, "tolerance": 0.1}),
        ];
        let got: BTreeMap<String, BTreeMap<u64, f64>> =
            [("a", 10.4), ("b", 1.3)].into_iter().map(|(k, v)| (k.to_string(), BTreeMap::from([(0, v)]))).collect();
        let (moved, table) = compare(&records, &got);
        assert_eq!(moved, 2);
        assert!(table.contains("| b | 1.0000 | 1.3000 | +0.3000 | 0.1000 | MOVED |"), "{table}");
        assert!(table.contains("| c | 2.0000 | - | - | 0.1000 | MISSING |"), "{table}");
        assert!(!table.contains("| a |"));
    }
}
