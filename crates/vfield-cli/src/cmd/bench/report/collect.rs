//! Reading a run folder: the records of the jobs that are done (their evaluations, training losses, ASRs and
//! paired differences) and the SIMD levels their done markers name. Only files: the shards of a run are merged
//! by reading what each wrote.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use serde_json::Value;

use super::super::Plan;
use super::super::graph::marker;
use super::super::plan::{job_dir, run_dir};
use super::super::rows::{BASELINES, POOL_ROW, TABLE5};
use super::{MINUS_STANDARD, Record};

fn read_json(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

fn key(v: &Value) -> (String, String, String) {
    let s = |k: &str| v[k].as_str().unwrap_or_default().to_string();
    (s("class"), s("metric"), s("difficulty"))
}

/// The records of one `vfield eval --json` (with `--bootstrap`): its metric rows with their intervals.
fn eval_records(v: &Value, row: &str, seed: u64, domain: &str, group: &str, boot: Option<&Value>) -> Vec<Record> {
    let intervals: BTreeMap<(String, String, String), [f64; 2]> = boot
        .and_then(Value::as_array)
        .map(|a| a.iter().map(|r| (key(r), [f(&r["ap_r40_ci"]["lo"]), f(&r["ap_r40_ci"]["hi"])])).collect())
        .unwrap_or_default();
    v["metrics"]
        .as_array()
        .map(|rows| {
            rows.iter()
                .map(|m| {
                    let k = key(m);
                    Record {
                        row: row.into(),
                        seed,
                        domain: domain.into(),
                        group: group.into(),
                        class: k.0.clone(),
                        metric: k.1.clone(),
                        iou: f(&m["iou"]),
                        difficulty: k.2.clone(),
                        ap_r40: f(&m["ap_r40"]),
                        ap_r11: Some(f(&m["ap_r11"])),
                        num_gt: m["num_gt"].as_u64(),
                        ci: intervals.get(&k).copied(),
                        counts: None,
                        over_seeds: None,
                    }
                })
                .collect()
        })
        .unwrap_or_default()
}

/// Every record the done jobs of a run folder hold.
///
/// # Errors
/// A job marked done whose outputs do not parse.
pub fn collect(root: &Path, plan: &Plan) -> Result<Vec<Record>> {
    let mut out = Vec::new();
    let done = |name: &str| marker(root, name).is_file();
    for seed in 0..plan.seeds {
        for r in &plan.rows {
            let name = format!("eval-{}-s{seed}", r.id);
            if !done(&name) {
                continue;
            }
            let dir = root.join(job_dir(&name));
            for domain in ["kitti", "waymo"] {
                let v = read_json(&dir.join(format!("{domain}.json")))?;
                let boot = v["bootstrap"]["sets"].get(0);
                out.extend(eval_records(&v, r.id, seed, domain, "", boot));
            }
            let groups = read_json(&dir.join("crashd_groups.json"))?;
            if let Some(g) = groups.as_object() {
                for (group, v) in g {
                    let mut recs = eval_records(v, r.id, seed, "crashd", group, v.get("bootstrap"));
                    for c in v["counts"].as_array().into_iter().flatten() {
                        let counts = [c["tp"].as_u64(), c["fp"].as_u64(), c["fn_"].as_u64()];
                        if let [Some(tp), Some(fp), Some(fn_)] = counts {
                            for rec in recs.iter_mut().filter(|x| {
                                x.metric == c["metric"].as_str().unwrap_or_default()
                                    && x.difficulty == c["difficulty"].as_str().unwrap_or_default()
                                    && x.class == c["class"].as_str().unwrap_or_default()
                            }) {
                                rec.counts = Some([tp, fp, fn_]);
                            }
                        }
                    }
                    out.extend(recs);
                }
            }
        }
        // The last epoch's training loss of every row: a number the smoke profile's few epochs already move.
        for r in &plan.rows {
            let job = format!("train-{}-s{seed}", r.id);
            if !done(&job) {
                continue;
            }
            let v = read_json(&root.join(run_dir(r.id, seed)).join("metrics.json"))?;
            if let Some(last) = v.as_array().and_then(|a| a.last()) {
                out.push(Record {
                    row: r.id.into(),
                    seed,
                    domain: "kitti".into(),
                    group: String::new(),
                    class: String::new(),
                    metric: "train_loss".into(),
                    iou: 0.0,
                    difficulty: String::new(),
                    ap_r40: f(&last["loss"]),
                    ap_r11: None,
                    num_gt: None,
                    ci: None,
                    counts: None,
                    over_seeds: None,
                });
            }
        }
        let mut asr = |row: &str, job: String| -> Result<()> {
            if !done(&job) {
                return Ok(());
            }
            let v = read_json(&root.join(job_dir(&job)).join("attack/attack.json"))?;
            out.push(Record {
                row: row.into(),
                seed,
                domain: "kitti".into(),
                group: String::new(),
                class: "Car".into(),
                metric: "asr".into(),
                iou: 0.7,
                difficulty: String::new(),
                ap_r40: f(&v["asr_percent"]),
                ap_r11: None,
                num_gt: v["found_clean"].as_u64(),
                ci: None,
                counts: None,
                over_seeds: None,
            });
            Ok(())
        };
        for r in &plan.rows {
            match r.id {
                id if BASELINES.contains(&id) => asr(id, format!("asr-{id}-s{seed}"))?,
                "vfield" => asr("vfield", format!("asr-field-full-s{seed}"))?,
                "no-learn" => asr("no-learn", format!("asr-field-no-learn-s{seed}"))?,
                POOL_ROW => asr(r.id, format!("asr-field-pool-s{seed}"))?,
                _ => {}
            }
        }
        for v in TABLE5 {
            asr(&format!("table5:{v}"), format!("asr-field-{v}-s{seed}"))?;
        }
    }
    // Each row's difference to the standard row, paired over frames and averaged over the seeds.
    for r in plan.rows.iter().filter(|r| r.id != "standard") {
        let job = format!("paired-{}", r.id);
        if !done(&job) {
            continue;
        }
        for domain in ["kitti", "crashd", "waymo"] {
            let v = read_json(&root.join(job_dir(&job)).join(format!("{domain}.json")))?;
            let parts: Vec<(String, &Value)> = if domain == "crashd" {
                v["groups"].as_object().map(|g| g.iter().map(|(k, x)| (k.clone(), x)).collect()).unwrap_or_default()
            } else {
                vec![(String::new(), &v["all"])]
            };
            for (group, p) in parts {
                for m in p["rows"].as_array().into_iter().flatten() {
                    let k = key(m);
                    out.push(Record {
                        row: r.id.into(),
                        seed: 0,
                        domain: domain.into(),
                        group: group.clone(),
                        class: k.0,
                        metric: MINUS_STANDARD.into(),
                        iou: f(&m["iou"]),
                        difficulty: k.2,
                        ap_r40: f(&m["ap_r40"]),
                        ap_r11: Some(f(&m["ap_r11"])),
                        num_gt: m["num_gt"].as_u64(),
                        ci: Some([f(&m["ap_r40_ci"]["lo"]), f(&m["ap_r40_ci"]["hi"])]),
                        counts: None,
                        over_seeds: p["pairs"].as_u64(),
                    });
                }
            }
        }
    }
    Ok(out)
}

/// The jobs that run the detector (train, learn fields, attack, predict), whose bytes depend on the CPU's SIMD level.
const DETECTOR_JOBS: [&str; 5] = ["train-", "fields-", "bank-", "asr-", "eval-"];

/// The SIMD levels the detector jobs of a run folder ran at (their done markers' `simd`; `not recorded` for a
/// marker written before it was), each with its jobs, sorted.
pub(super) fn simd_levels(root: &Path) -> BTreeMap<String, Vec<String>> {
    let mut out: BTreeMap<String, Vec<String>> = BTreeMap::new();
    let Ok(dir) = std::fs::read_dir(root.join(job_dir(""))) else { return out };
    for e in dir.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if !DETECTOR_JOBS.iter().any(|p| name.starts_with(p)) {
            continue;
        }
        let text = std::fs::read_to_string(marker(root, &name)).ok();
        if let Some(v) = text.and_then(|t| serde_json::from_str::<Value>(&t).ok()) {
            out.entry(v["simd"].as_str().unwrap_or("not recorded").to_string()).or_default().push(name);
        }
    }
    for jobs in out.values_mut() {
        jobs.sort();
    }
    out
}
