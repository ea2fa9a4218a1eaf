//! The benchmark's plan: its profiles, and the jobs that produce its rows (`super::rows`), each a list of steps
//! with its dependencies. Every path in a job is
//! relative to the benchmark's folder (the jobs run there), so that a folder moved elsewhere keeps its work.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use vfield_detect::config::{AugmentStep, Config};

use super::data::{TestSet, data_jobs};
use super::paired::paired_jobs;
use super::rows::{BASELINES, POOL_ROW, Row, TABLE5};

/// The sizes of one benchmark run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Profile {
    /// `smoke`, `default` or `paper`.
    pub name: String,
    /// The detector's built-in network profile (`tiny`, `small`, `kitti`).
    pub network: String,
    /// Training epochs of every row.
    pub epochs: usize,
    /// `vfield sim kitti --frames` (half train, half val).
    pub kitti_frames: usize,
    /// `vfield sim crashd --frames` (damaged scenes, each with its clean twin).
    pub crashd_scenes: usize,
    /// `vfield sim waymo --frames`.
    pub waymo_frames: usize,
    /// Objects GT sampling adds per scene (the standard augmentation).
    pub sample_count: usize,
    /// Field variants per group (N).
    pub variants: usize,
    /// Field-learning epochs.
    pub learn_epochs: usize,
    /// Proposal score threshold of the adversarial loss (the paper: 0.1; a tiny detector scores lower).
    pub min_score: f64,
    /// Optimisation steps of each sample-specific baseline example (their budget's default when absent).
    pub baseline_iterations: Option<usize>,
    /// Bootstrap resamples of every AP interval.
    pub bootstrap: usize,
    /// Backend of every step (`flex`, `wgpu`).
    pub device: String,
}

/// The simulator seeds of the embedded sets: fixed, so that every run of a profile sees the same data.
pub const SIM_SEEDS: [(&str, u64); 3] = [("kitti", 7), ("crashd", 11), ("waymo", 13)];

impl Profile {
    /// The profile of a name.
    ///
    /// # Errors
    /// An unknown name.
    pub fn named(name: &str) -> Result<Self> {
        let p = match name {
            // A plumbing check: every job and the report, in about a minute with the release binary.
            "smoke" => Self {
                name: name.into(),
                network: "tiny".into(),
                epochs: 2,
                kitti_frames: 16,
                crashd_scenes: 4,
                waymo_frames: 4,
                sample_count: 5,
                variants: 2,
                learn_epochs: 1,
                min_score: 0.02,
                baseline_iterations: Some(2),
                bootstrap: 50,
                device: "flex".into(),
            },
            // The learning check's data and schedule for every row (docs/BENCHMARKS.md: 61.7 3D AP R40 moderate
            // for the standard row), the paper's G = 12 x N = 6 fields, and out-of-domain sets of about 375
            // visible cars a group (docs/EVALUATION.md).
            "default" => Self {
                name: name.into(),
                network: "small".into(),
                epochs: 34,
                kitti_frames: 600,
                crashd_scenes: 600,
                waymo_frames: 300,
                sample_count: 10,
                variants: 6,
                learn_epochs: 5,
                min_score: 0.1,
                baseline_iterations: None,
                bootstrap: 1000,
                device: "flex".into(),
            },
            // The paper's network and schedule (OpenPCDet's KITTI PointPillars: 80 epochs), for a GPU machine.
            "paper" => Self {
                name: name.into(),
                network: "kitti".into(),
                epochs: 80,
                kitti_frames: 2000,
                crashd_scenes: 600,
                waymo_frames: 400,
                sample_count: 15,
                variants: 6,
                learn_epochs: 5,
                min_score: 0.1,
                baseline_iterations: None,
                bootstrap: 1000,
                device: "wgpu".into(),
            },
            other => bail!("unknown profile `{other}` (known: smoke, default, paper)"),
        };
        Ok(p)
    }
}

/// One step of a job.
#[derive(Debug, Clone, PartialEq)]
pub enum Step {
    /// `vfield ARGS`, its output appended to the job's log; with `capture`, its stdout also written there.
    Vfield { args: Vec<String>, capture: Option<PathBuf> },
    /// Writes a detector configuration; with `sn_from`, the SN step of that `vfield stats sizes` output is
    /// inserted at `sn_at` in its augmentation list when the step runs.
    DetectorConfig { path: PathBuf, config: Box<Config>, sn_from: Option<PathBuf>, sn_at: usize },
    /// Writes a text file.
    Text { path: PathBuf, text: String },
    /// Removes a folder (what a step that does not resume left there).
    Clear { path: PathBuf },
}

/// One job: a directory `jobs/NAME/` with a done marker, steps, and the jobs it needs.
#[derive(Debug, Clone, PartialEq)]
pub struct Job {
    /// Its name (and directory).
    pub name: String,
    /// The jobs whose outputs it reads.
    pub deps: Vec<String>,
    /// What it runs, in order.
    pub steps: Vec<Step>,
    /// Its expected cost relative to the others (for the ETA and nothing else).
    pub cost: f64,
}

/// Where the datasets of a run come from: rendered by jobs of the run, or folders the user gives.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Sources {
    /// A real (or other) KITTI root in place of the KITTI-like set.
    pub kitti: Option<PathBuf>,
    /// A Waymo KITTI-format root in place of the Waymo-like set.
    pub waymo: Option<PathBuf>,
    /// A CrashD set in place of the CrashD-like set: in the KITTI layout (with the class-folder split files in
    /// `ImageSets/`), or native (then `crashd_native`, and a job converts it: `vfield convert crashd`).
    pub crashd: Option<PathBuf>,
    /// `crashd` is in CrashD's native layout.
    #[serde(default)]
    pub crashd_native: bool,
}

/// The folder of a job.
pub fn job_dir(name: &str) -> PathBuf {
    Path::new("jobs").join(name)
}

pub(super) fn s(p: &Path) -> String {
    p.to_string_lossy().into_owned()
}

pub(super) fn args(a: &[&str]) -> Vec<String> {
    a.iter().map(|x| (*x).to_string()).collect()
}

/// One training of a row: its run folder's suffix and the SN statistics job it resizes with (SN rows only).
#[derive(Debug, Clone, Copy, PartialEq)]
struct SnTarget {
    suffix: &'static str,
    delta_job: &'static str,
}

impl SnTarget {
    /// The run id of row `id`'s training for this target.
    fn run_id(self, id: &str) -> String {
        format!("{id}{}", self.suffix)
    }

    /// The `vfield stats sizes` output the training resizes with.
    fn delta_file(self) -> PathBuf {
        job_dir(self.delta_job).join("sn.toml")
    }
}

const SN_WAYMO: SnTarget = SnTarget { suffix: "", delta_job: "sn-delta" };
const SN_CRASHD: SnTarget = SnTarget { suffix: "-crashd", delta_job: "sn-delta-crashd" };

/// Whether row `id` resizes its cars by SN (and so trains once per target).
fn is_sn(id: &str) -> bool {
    id.contains("sn")
}

/// The trainings of a row: one, or for an SN row one per target domain, as the paper adapts to Waymo and to CrashD
/// with each one's mean box size (the run `ID` for Waymo and the KITTI columns, `ID-crashd` for CrashD).
fn sn_targets(id: &str) -> Vec<SnTarget> {
    if is_sn(id) { vec![SN_WAYMO, SN_CRASHD] } else { vec![SN_WAYMO] }
}

/// The bank a seed's 3D-VField rows train with, and the no-learn one.
fn bank_path(seed: u64) -> PathBuf {
    job_dir(&format!("bank-s{seed}")).join("bank.safetensors")
}

/// The pooled-bank row's bank (one job for every seed) and its job.
fn pool_bank() -> (String, PathBuf) {
    ("bank-pool".to_string(), job_dir("bank-pool").join("bank.safetensors"))
}

fn table5_bank(variant: &str, seed: u64) -> (String, PathBuf) {
    if variant == "full" {
        return (format!("bank-s{seed}"), bank_path(seed));
    }
    let name = format!("bank-{variant}-s{seed}");
    let path = job_dir(&name).join("bank.safetensors");
    (name, path)
}

fn learn_toml(p: &Profile, variant: &str, variants: usize, seed: u64) -> String {
    format!(
        "name = \"bench-{variant}-s{seed}\"\n[learn]\nvariant = \"{variant}\"\nvariants = {variants}\nepochs = {}\n\
         seed = {seed}\nmin_score = {}\n",
        if variant == "no-learn" { 1 } else { p.learn_epochs },
        p.min_score
    )
}

/// The cache of the baselines' adversarial examples, one for the whole run (relative to the run folder): the rows
/// and ASR attacks of L2, removal and generation find each other's first optimisation of a batch there
/// (`vfield_core::adversarial`). Its folders are keyed by the detector's weights and the budget, so a job whose
/// inputs changed never reads a stale example.
pub fn examples_root() -> PathBuf {
    PathBuf::from("examples")
}

/// The run folder of a row's detector.
pub fn run_dir(row: &str, seed: u64) -> PathBuf {
    job_dir(&format!("train-{row}-s{seed}")).join("run")
}

/// All jobs of a benchmark, in an order where every job comes after the jobs it needs.
///
/// # Errors
/// A built-in network profile that does not parse (a bug).
pub fn jobs(p: &Profile, src: &Sources, rows: &[Row], seeds: u64) -> Result<Vec<Job>> {
    let mut jobs = Vec::new();
    let data = data_jobs(p, src, &mut jobs);
    if rows.iter().any(|r| is_sn(r.id)) {
        // The paper adapts to each target with its own statistics ("the average box dimensions in the target
        // datasets (i.e., Waymo and CrashD)"): the SN rows' CrashD columns come from a second training with these.
        let targets = [(SN_WAYMO, &data.waymo, &data.waymo_jobs), (SN_CRASHD, &data.crashd, &data.crashd_jobs)];
        for (sn, target, target_jobs) in targets {
            jobs.push(Job {
                name: sn.delta_job.into(),
                deps: [data.kitti_jobs.clone(), target_jobs.clone()].concat(),
                steps: vec![Step::Vfield {
                    args: args(&["stats", "sizes", "--source", &s(&data.kitti), "--target", &s(target)]),
                    capture: Some(sn.delta_file()),
                }],
                cost: 1.0,
            });
        }
    }
    let base = Config::builtin(&p.network).with_context(|| format!("the built-in `{}` profile", p.network))?;
    let train_cost = (p.kitti_frames * p.epochs) as f64 * 0.05;
    let needs_bank = rows.iter().any(|r| r.id.starts_with("vfield"));
    let pooled = rows.iter().any(|r| r.id == POOL_ROW);
    if pooled {
        // One bank of every seed's variants; the graph orders it after the last seed's bank.
        if seeds < 2 {
            bail!("the `{POOL_ROW}` row pools the banks of every seed: it needs --seeds 2 or more");
        }
        let (name, path) = pool_bank();
        let banks: Vec<(String, PathBuf)> = (0..seeds).map(|k| table5_bank("full", k)).collect();
        let mut pool = args(&["bank", "pool", "--out", &s(&path)]);
        pool.extend(banks.iter().map(|(_, bank)| s(bank)));
        jobs.push(Job {
            name,
            deps: banks.into_iter().map(|(job, _)| job).collect(),
            steps: vec![Step::Vfield { args: pool, capture: None }],
            cost: 0.5,
        });
    }
    for seed in 0..seeds {
        // The standard row's detector: the one every field and every attack is learned against.
        let mut row_ids: Vec<&str> = rows.iter().map(|r| r.id).collect();
        if !row_ids.contains(&"standard") {
            row_ids.insert(0, "standard");
        }
        let standard = run_dir("standard", seed);
        let standard_job = format!("train-standard-s{seed}");
        let device = p.device.as_str();
        // Field banks: the 3D-VField bank in one shard job per variant (the unit `vfield learn --shard` splits),
        // merged; Table 5's other variants (one variant each: their ASR, and the no-learn row's bank).
        let full = table5_bank("full", seed);
        let mut shard_jobs = Vec::new();
        for i in 0..p.variants {
            let name = format!("fields-s{seed}-{i}of{}", p.variants);
            shard_jobs.push(name.clone());
            let cfg = job_dir(&name).join("learn.toml");
            jobs.push(Job {
                name: name.clone(),
                deps: [data.kitti_jobs.clone(), vec![standard_job.clone()]].concat(),
                steps: vec![
                    Step::Text { path: cfg.clone(), text: learn_toml(p, "full", p.variants, seed) },
                    Step::Vfield {
                        args: args(&[
                            "learn",
                            "--run",
                            &s(&standard),
                            "--data",
                            &s(&data.kitti),
                            "--out",
                            &s(&job_dir(&name).join("bank.safetensors")),
                            "--config",
                            &s(&cfg),
                            "--shard",
                            &format!("{i}/{}", p.variants),
                            "--device",
                            device,
                            "--quiet",
                        ]),
                        capture: None,
                    },
                ],
                cost: train_cost * 0.15,
            });
        }
        let mut merge = args(&["bank", "merge", "--out", &s(&full.1)]);
        for (i, n) in shard_jobs.iter().enumerate() {
            merge.push(s(&job_dir(n).join(format!("bank.shard-{i}-of-{}.safetensors", p.variants))));
        }
        jobs.push(Job {
            name: full.0.clone(),
            deps: shard_jobs,
            steps: vec![Step::Vfield { args: merge, capture: None }],
            cost: 0.5,
        });
        for variant in TABLE5.iter().filter(|v| **v != "full") {
            let (name, path) = table5_bank(variant, seed);
            let cfg = job_dir(&name).join("learn.toml");
            jobs.push(Job {
                name: name.clone(),
                deps: [data.kitti_jobs.clone(), vec![standard_job.clone()]].concat(),
                steps: vec![
                    Step::Text { path: cfg.clone(), text: learn_toml(p, variant, 1, seed) },
                    Step::Vfield {
                        args: args(&[
                            "learn",
                            "--run",
                            &s(&standard),
                            "--data",
                            &s(&data.kitti),
                            "--out",
                            &s(&path),
                            "--config",
                            &s(&cfg),
                            "--device",
                            device,
                            "--quiet",
                        ]),
                        capture: None,
                    },
                ],
                cost: if *variant == "no-learn" { 1.0 } else { train_cost * 0.15 },
            });
        }
        // Training every row; an SN row twice, adapted to the Waymo(-like) sizes and to the CrashD(-like) ones.
        for (id, target) in row_ids.iter().flat_map(|id| sn_targets(id).into_iter().map(move |t| (id, t))) {
            let run_id = target.run_id(id);
            let name = format!("train-{run_id}-s{seed}");
            let mut cfg = base.clone();
            cfg.name = format!("bench-{run_id}-s{seed}");
            cfg.train.epochs = p.epochs;
            cfg.train.seed = seed;
            let mut aug = vfield_detect::config::standard_augment(p.sample_count);
            let mut deps = data.kitti_jobs.clone();
            let mut sn_at = None;
            match *id {
                "no-augm" => aug.retain(|a| matches!(a, AugmentStep::RangeFilter | AugmentStep::PointShuffle)),
                "no-obj-sampl" => aug.retain(|a| !matches!(a, AugmentStep::GtSampling { .. })),
                "standard" => {}
                "vfield" | "vfield-sn" | "no-learn" | POOL_ROW => {
                    let (job, bank) = match *id {
                        "no-learn" => table5_bank("no-learn", seed),
                        POOL_ROW => pool_bank(),
                        _ => full.clone(),
                    };
                    // A bank path relative to the run folder, where the training process runs.
                    aug.insert(0, AugmentStep::Vfield { bank, fraction: None });
                    deps.push(job);
                    if *id == "vfield-sn" {
                        sn_at = Some(1);
                    }
                }
                "sn" => sn_at = Some(0),
                method if BASELINES.contains(&method) => {
                    aug.insert(
                        0,
                        AugmentStep::Adversarial {
                            method: method.to_string(),
                            detector: standard.clone(),
                            cache: examples_root(),
                            fraction: None,
                            iterations: p.baseline_iterations,
                        },
                    );
                    deps.push(standard_job.clone());
                }
                other => bail!("no recipe for row `{other}`"),
            }
            if sn_at.is_some() {
                deps.push(target.delta_job.into());
            }
            cfg.augment = aug;
            let config_path = job_dir(&name).join("config.toml");
            let mut train = args(&[
                "train",
                "--config",
                &s(&config_path),
                "--data",
                &s(&data.kitti),
                "--out",
                &s(&run_dir(&run_id, seed)),
                "--resume",
                "--quiet",
                "--device",
                device,
            ]);
            if src.kitti.is_some() {
                train.push("--allow-unlabelled".into());
            }
            jobs.push(Job {
                name,
                deps,
                steps: vec![
                    Step::DetectorConfig {
                        path: config_path,
                        config: Box::new(cfg),
                        sn_from: sn_at.map(|_| target.delta_file()),
                        sn_at: sn_at.unwrap_or(0),
                    },
                    Step::Vfield { args: train, capture: None },
                ],
                cost: train_cost * if BASELINES.contains(id) { 1.3 } else { 1.0 },
            });
        }
        // Evaluating every row on the three domains.
        for id in &row_ids {
            if !rows.iter().any(|r| r.id == *id) {
                continue;
            }
            let name = format!("eval-{id}-s{seed}");
            let dir = job_dir(&name);
            let run = run_dir(id, seed);
            // An SN row's CrashD columns come from its training adapted to the CrashD(-like) sizes.
            let crashd_target = is_sn(id).then_some(SN_CRASHD);
            let crashd_run = crashd_target.map_or(run.clone(), |t| run_dir(&t.run_id(id), seed));
            let boot = p.bootstrap.to_string();
            let predict = |run: &Path, data: &Path, split: &str, out: &str, transfer: bool| {
                let mut a = args(&[
                    "predict",
                    "--run",
                    &s(run),
                    "--data",
                    &s(data),
                    "--split",
                    split,
                    "--out",
                    &s(&dir.join(out)),
                    "--device",
                    device,
                ]);
                if transfer {
                    a.push("--transfer".into());
                }
                Step::Vfield { args: a, capture: None }
            };
            let eval = |t: &TestSet, extra: &[&str]| {
                let mut a = args(&[
                    "eval",
                    "--gt",
                    &s(&t.gt),
                    "--pred",
                    &s(&dir.join(format!("pred_{}", t.domain))),
                    "--classes",
                    "Car",
                    "--bootstrap",
                    &boot,
                    "--json",
                    &s(&dir.join(format!("{}.json", t.domain))),
                    "--quiet",
                ]);
                a.extend(t.protocol.iter().cloned());
                a.extend(extra.iter().map(|x| (*x).to_string()));
                Step::Vfield { args: a, capture: None }
            };
            let [kitti, crashd, waymo] = data.test_sets();
            let groups_json = s(&dir.join("crashd_groups.json"));
            let plots = s(&dir.join("pr"));
            jobs.push(Job {
                name: name.clone(),
                deps: [
                    data.jobs.clone(),
                    vec![format!("train-{id}-s{seed}")],
                    crashd_target.iter().map(|t| format!("train-{}-s{seed}", t.run_id(id))).collect(),
                ]
                .concat(),
                steps: vec![
                    predict(&run, &data.kitti, "val", "pred_kitti", false),
                    eval(&kitti, &["--plots", &plots]),
                    predict(&crashd_run, &data.crashd, "", "pred_crashd", false),
                    eval(&crashd, &["--groups-json", &groups_json]),
                    predict(&run, &data.waymo, "", "pred_waymo", true),
                    eval(&waymo, &[]),
                ],
                cost: (p.kitti_frames / 2 + p.crashd_scenes * 2 + p.waymo_frames) as f64 * 0.02 + 2.0,
            });
        }
        // The ASR column (each adversarial method against the standard detector on the val split, the baselines
        // learned on it as the paper's were) and Table 5 (the four field variants).
        let mut attacks: Vec<(String, Vec<String>, Vec<String>)> = Vec::new();
        for method in BASELINES.iter().filter(|m| rows.iter().any(|r| r.id == **m)) {
            let mut a = vec!["--method".to_string(), (*method).to_string(), "--cache".to_string(), s(&examples_root())];
            if let Some(it) = p.baseline_iterations {
                a.extend(["--iterations".to_string(), it.to_string()]);
            }
            attacks.push(((*method).to_string(), a, vec![standard_job.clone()]));
        }
        if needs_bank || rows.iter().any(|r| r.id == "no-learn") {
            for variant in TABLE5 {
                let (job, bank) = table5_bank(variant, seed);
                attacks.push((
                    format!("field-{variant}"),
                    vec!["--bank".to_string(), s(&bank)],
                    vec![standard_job.clone(), job],
                ));
            }
        }
        if pooled {
            // The pooled bank's ASR against this seed's standard detector (1 / seeds of its variants were learned
            // against it; the rest transfer from the other seeds' detectors).
            let (job, bank) = pool_bank();
            attacks.push(("field-pool".into(), vec!["--bank".to_string(), s(&bank)], vec![standard_job.clone(), job]));
        }
        for (what, extra, deps) in attacks {
            let name = format!("asr-{what}-s{seed}");
            let out = job_dir(&name).join("attack");
            let mut a = args(&[
                "attack",
                "--run",
                &s(&standard),
                "--data",
                &s(&data.kitti),
                "--split",
                "val",
                "--out",
                &s(&out),
                "--seed",
                &seed.to_string(),
                "--device",
                device,
            ]);
            a.extend(extra);
            let cost = if what.starts_with("field") { 1.0 } else { train_cost * 0.2 };
            jobs.push(Job {
                name,
                deps: [data.kitti_jobs.clone(), deps].concat(),
                steps: vec![Step::Vfield { args: a, capture: None }],
                cost,
            });
        }
        // The figure of a car under a learned field.
        if needs_bank {
            let name = format!("figure-field-s{seed}");
            let dir = job_dir(&name);
            jobs.push(Job {
                name: name.clone(),
                deps: [data.kitti_jobs.clone(), vec![full.0.clone()]].concat(),
                steps: vec![Step::Vfield {
                    args: args(&[
                        "render",
                        "field",
                        "--bank",
                        &s(&full.1),
                        "--data",
                        &s(&data.kitti),
                        "--out",
                        &s(&dir.join("field.png")),
                    ]),
                    capture: None,
                }],
                cost: 0.5,
            });
        }
    }
    // Each row's difference to the standard row on every test set, paired over frames and averaged over seeds.
    jobs.extend(paired_jobs(p, &data, rows, seeds));
    // Only the jobs something needs: the banks and attacks of rows not asked for are dropped.
    prune(&mut jobs);
    topological(jobs)
}

/// The jobs in an order where each comes after those it needs, otherwise in the order given (stable).
fn topological(mut rest: Vec<Job>) -> Result<Vec<Job>> {
    let mut out: Vec<Job> = Vec::with_capacity(rest.len());
    let mut placed = std::collections::BTreeSet::new();
    while !rest.is_empty() {
        let i = rest
            .iter()
            .position(|j| j.deps.iter().all(|d| placed.contains(d)))
            .with_context(|| format!("job `{}` needs a job that is not planned (or a cycle)", rest[0].name))?;
        let j = rest.remove(i);
        placed.insert(j.name.clone());
        out.push(j);
    }
    Ok(out)
}

/// Drops the jobs nothing needs: banks and datasets that no evaluation, attack, figure or training run of the asked
/// rows reads (training runs exist only for the asked rows and the standard one, which the fields and attacks are
/// learned against).
fn prune(jobs: &mut Vec<Job>) {
    let wanted = |j: &Job| {
        j.name.starts_with("eval-")
            || j.name.starts_with("paired-")
            || j.name.starts_with("asr-")
            || j.name.starts_with("figure-")
            || j.name.starts_with("train-")
    };
    let keep = with_needs(jobs, jobs.iter().filter(|j| wanted(j)).map(|j| j.name.clone()).collect());
    jobs.retain(|j| keep.contains(&j.name));
}

/// `keep` and every job its jobs need, transitively (`prune`, and `--only` through `graph::needed_by`). `jobs`
/// are in dependency order, as every plan is (each job after those it needs), so one backward pass suffices.
pub fn with_needs(jobs: &[Job], mut keep: std::collections::BTreeSet<String>) -> std::collections::BTreeSet<String> {
    for j in jobs.iter().rev() {
        if keep.contains(&j.name) {
            keep.extend(j.deps.iter().cloned());
        }
    }
    keep
}

#[cfg(test)]
mod tests {
    use super::super::rows::{ROWS, row};
    use super::*;

    fn names(rows: &[&str], seeds: u64, src: &Sources) -> Vec<String> {
        let p = Profile::named("smoke").unwrap();
        let rows: Vec<Row> = rows.iter().map(|r| row(r).unwrap()).collect();
        jobs(&p, src, &rows, seeds).unwrap().into_iter().map(|j| j.name).collect()
    }

    #[test]
    fn the_pooled_row_trains_every_seed_with_one_bank_of_every_seeds_variants() {
        let p = Profile::named("smoke").unwrap();
        let rows = [row("standard").unwrap(), row(POOL_ROW).unwrap()];
        let js = jobs(&p, &Sources::default(), &rows, 3).unwrap();
        let job = |name: &str| js.iter().position(|j| j.name == name).unwrap_or_else(|| panic!("no job {name}"));
        let pool = &js[job("bank-pool")];
        assert_eq!(pool.deps, ["bank-s0", "bank-s1", "bank-s2"]);
        let Step::Vfield { args, .. } = &pool.steps[0] else { panic!("{:?}", pool.steps[0]) };
        let banks: Vec<String> = (0..3).map(|k| s(&bank_path(k))).collect();
        assert_eq!(args[..4], ["bank", "pool", "--out", &s(&pool_bank().1)]);
        assert_eq!(args[4..], banks[..]);
        for seed in 0..3 {
            // Each training after the pool (planned after the last seed's bank), with the pooled bank.
            let t = job(&format!("train-{POOL_ROW}-s{seed}"));
            assert!(js[t].deps.contains(&"bank-pool".to_string()) && t > job("bank-pool") && t > job("bank-s2"));
            let Step::DetectorConfig { config, .. } = &js[t].steps[0] else { panic!("{:?}", js[t].steps[0]) };
            let banks: Vec<&PathBuf> = config
                .augment
                .iter()
                .filter_map(|a| match a {
                    AugmentStep::Vfield { bank, .. } => Some(bank),
                    _ => None,
                })
                .collect();
            assert_eq!(banks, [&pool_bank().1]);
            // Its ASR against each seed's standard detector, and its evaluation and pairing like any row's.
            let a = job(&format!("asr-field-pool-s{seed}"));
            assert!(
                js[a].deps.contains(&format!("train-standard-s{seed}")) && js[a].deps.contains(&"bank-pool".into())
            );
            job(&format!("eval-{POOL_ROW}-s{seed}"));
        }
        job(&format!("paired-{POOL_ROW}"));
        // Without the row, no pool; with one seed, nothing to pool.
        let plain = jobs(&p, &Sources::default(), &[row("vfield").unwrap()], 3).unwrap();
        assert!(!plain.iter().any(|j| j.name.contains("pool")));
        let e = jobs(&p, &Sources::default(), &rows, 1).unwrap_err().to_string();
        assert!(e.contains("needs --seeds 2 or more"), "{e}");
        // The default table leaves it out, and `--rows` finds it.
        assert!(!ROWS.iter().any(|r| r.id == POOL_ROW));
        assert_eq!(row(POOL_ROW).unwrap().label, "3D-VField, pooled bank (every seed's)");
    }

    #[test]
    fn the_jobs_are_what_the_rows_need_and_in_dependency_order() {
        let all: Vec<&str> = ROWS.iter().map(|r| r.id).collect();
        let p = Profile::named("smoke").unwrap();
        let rows: Vec<Row> = ROWS.to_vec();
        let js = jobs(&p, &Sources::default(), &rows, 2).unwrap();
        for (i, j) in js.iter().enumerate() {
            for d in &j.deps {
                assert!(js[..i].iter().any(|x| &x.name == d), "{} needs {d}, not before it", j.name);
            }
        }
        let n = names(&all, 2, &Sources::default());
        for seed in 0..2 {
            for r in &all {
                assert!(n.contains(&format!("train-{r}-s{seed}")) && n.contains(&format!("eval-{r}-s{seed}")));
            }
            assert!(n.contains(&format!("bank-s{seed}")) && n.contains(&format!("fields-s{seed}-1of2")));
        }
        // Every other row is compared with the standard one, paired over frames, over every seed and test set.
        assert!(!n.contains(&"paired-standard".to_string()));
        for r in all.iter().filter(|r| **r != "standard") {
            let j = js.iter().find(|j| j.name == format!("paired-{r}")).unwrap();
            for seed in 0..2 {
                assert!(
                    j.deps.contains(&format!("eval-{r}-s{seed}")) && j.deps.contains(&format!("eval-standard-s{seed}"))
                );
            }
            assert_eq!(j.steps.len(), 3);
            for st in &j.steps {
                let Step::Vfield { args, .. } = st else { panic!("{st:?}") };
                let pairs: Vec<(&str, &str)> = args
                    .iter()
                    .enumerate()
                    .filter(|(_, a)| *a == "--pair")
                    .map(|(i, _)| (args[i + 1].as_str(), args[i + 2].as_str()))
                    .collect();
                assert_eq!(pairs.len(), 2, "{args:?}");
                for (seed, (base, other)) in pairs.iter().enumerate() {
                    assert!(base.contains(&format!("eval-standard-s{seed}/pred_")), "{base}");
                    assert!(other.contains(&format!("eval-{r}-s{seed}/pred_")), "{other}");
                }
            }
        }
        // Without the standard row there is nothing to compare with.
        assert!(!names(&["vfield"], 2, &Sources::default()).iter().any(|j| j.starts_with("paired-")));
        // Training, fields, banks and attacks read the KITTI-like set alone, so another test set retrains nothing;
        // the evaluations need every set, the SN statistics the Waymo-like one too.
        for j in &js {
            let data: Vec<&String> = j.deps.iter().filter(|d| d.starts_with("data-")).collect();
            let expected: &[&str] = if j.name.starts_with("eval-") || j.name.starts_with("paired-") {
                &["data-kitti", "data-crashd", "data-waymo"]
            } else if j.name == "sn-delta" {
                &["data-kitti", "data-waymo"]
            } else if j.name == "sn-delta-crashd" {
                &["data-kitti", "data-crashd"]
            } else if j.name.starts_with("train-")
                || j.name.starts_with("fields-")
                || j.name.starts_with("bank-no")
                || j.name.starts_with("bank-unleash")
                || j.name.starts_with("bank-ray")
                || j.name.starts_with("asr-")
                || j.name.starts_with("figure-")
            {
                &["data-kitti"]
            } else {
                &[]
            };
            assert_eq!(data, expected, "{}", j.name);
        }
        // A rendered set's job holds the renderer's version, so a simulator that renders other bytes renders it again.
        for kind in [vfield_sim::dataset::DatasetKind::Kitti, vfield_sim::dataset::DatasetKind::Crashd] {
            let j = js.iter().find(|j| j.name == format!("data-{}", kind.name())).unwrap();
            let version = format!("renderer version {}", kind.render_version());
            assert!(
                j.steps.iter().any(|st| matches!(st, Step::Text { text, .. } if text.contains(&version))),
                "{}",
                j.name
            );
        }
        // Only the standard row: no field, no SN, no attack.
        let std = names(&["standard"], 1, &Sources::default());
        assert_eq!(std, ["data-kitti", "data-crashd", "data-waymo", "train-standard-s0", "eval-standard-s0"]);
        // SN needs the size statistics; a baseline its own attack.
        let sn = names(&["sn", "l2"], 1, &Sources::default());
        assert!(sn.contains(&"sn-delta".to_string()) && sn.contains(&"asr-l2-s0".to_string()));
        assert!(!sn.iter().any(|j| j.starts_with("bank")), "{sn:?}");
        // An SN row trains twice, adapted to each target's sizes, and its CrashD columns come from the CrashD one.
        assert!(sn.contains(&"sn-delta-crashd".to_string()) && sn.contains(&"train-sn-crashd-s0".to_string()));
        let sn_jobs = jobs(&p, &Sources::default(), &[row("sn").unwrap()], 1).unwrap();
        let eval = sn_jobs.iter().find(|j| j.name == "eval-sn-s0").unwrap();
        assert!(
            eval.deps.contains(&"train-sn-s0".to_string()) && eval.deps.contains(&"train-sn-crashd-s0".to_string())
        );
        let predicts: Vec<(String, String)> = eval
            .steps
            .iter()
            .filter_map(|st| match st {
                Step::Vfield { args, .. } if args[0] == "predict" => {
                    let at = |k: &str| args[args.iter().position(|a| a == k).unwrap() + 1].clone();
                    Some((at("--run"), at("--out")))
                }
                _ => None,
            })
            .collect();
        let run_of = |out: &str| predicts.iter().find(|(_, o)| o.ends_with(out)).unwrap().0.clone();
        assert_eq!(run_of("pred_kitti"), s(&run_dir("sn", 0)));
        assert_eq!(run_of("pred_waymo"), s(&run_dir("sn", 0)));
        assert_eq!(run_of("pred_crashd"), s(&run_dir("sn-crashd", 0)));
        let sn_from = |name: &str| match &sn_jobs.iter().find(|j| j.name == name).unwrap().steps[0] {
            Step::DetectorConfig { sn_from, .. } => sn_from.clone().unwrap(),
            other => panic!("{other:?}"),
        };
        assert_eq!(sn_from("train-sn-s0"), job_dir("sn-delta").join("sn.toml"));
        assert_eq!(sn_from("train-sn-crashd-s0"), job_dir("sn-delta-crashd").join("sn.toml"));
        // Other rows train once and predict every set with that detector.
        assert!(!names(&["vfield"], 1, &Sources::default()).iter().any(|j| j.contains("crashd-s")));
        // Real data replaces the rendered sets.
        let real = Sources {
            kitti: Some("/data/kitti".into()),
            waymo: None,
            crashd: Some("/data/crashd".into()),
            crashd_native: false,
        };
        let r = names(&["standard"], 1, &real);
        assert_eq!(r, ["data-waymo", "train-standard-s0", "eval-standard-s0"]);
        // Native CrashD is converted first.
        let native = Sources { crashd_native: true, ..real };
        let r = names(&["standard"], 1, &native);
        assert_eq!(r, ["data-waymo", "data-crashd", "train-standard-s0", "eval-standard-s0"]);
        assert!(row("nope").is_err() && Profile::named("huge").is_err());
    }

    #[test]
    fn each_row_trains_with_its_augmentation() {
        let p = Profile::named("smoke").unwrap();
        let js = jobs(&p, &Sources::default(), &ROWS, 1).unwrap();
        let cfg = |row: &str| {
            let j = js.iter().find(|j| j.name == format!("train-{row}-s0")).unwrap();
            match &j.steps[0] {
                Step::DetectorConfig { config, sn_from, sn_at, .. } => ((**config).clone(), sn_from.clone(), *sn_at),
                other => panic!("{other:?}"),
            }
        };
        let kinds = |row: &str| -> Vec<String> {
            cfg(row).0.augment.iter().map(|a| format!("{a:?}").split([' ', '{']).next().unwrap().to_string()).collect()
        };
        assert_eq!(kinds("no-augm"), ["RangeFilter", "PointShuffle"]);
        assert!(!kinds("no-obj-sampl").contains(&"GtSampling".to_string()));
        assert_eq!(kinds("standard")[0], "GtSampling");
        assert_eq!(kinds("vfield")[0], "Vfield");
        assert_eq!(kinds("l2")[0], "Adversarial");
        // The baselines' rows and attacks share one cache of examples, where L2, removal and generation find each
        // other's first optimisation.
        for row in BASELINES {
            match &cfg(row).0.augment[0] {
                AugmentStep::Adversarial { cache, .. } => assert_eq!(cache, &examples_root(), "{row}"),
                other => panic!("{other:?}"),
            }
            let j = js.iter().find(|j| j.name == format!("asr-{row}-s0")).unwrap();
            let Step::Vfield { args, .. } = &j.steps[0] else { panic!("{:?}", j.steps[0]) };
            let at = args.iter().position(|a| a == "--cache").unwrap();
            assert_eq!(args[at + 1], s(&examples_root()), "{row}");
        }
        let (c, sn, at) = cfg("vfield-sn");
        assert_eq!((sn.is_some(), at, c.train.seed, c.train.epochs), (true, 1, 0, p.epochs));
        assert!(cfg("standard").1.is_none());
        // The no-learn row trains with the no-learn bank, 3D-VField with the learned one.
        let bank = |row: &str| match &cfg(row).0.augment[0] {
            AugmentStep::Vfield { bank, .. } => bank.clone(),
            other => panic!("{other:?}"),
        };
        assert_eq!(bank("vfield"), bank_path(0));
        assert_ne!(bank("no-learn"), bank_path(0));
    }
}
