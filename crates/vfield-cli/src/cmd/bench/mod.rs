//! `vfield bench kitti`: the paper's Table 1 (PointPillars block, plus the no-learn row) as a job graph, on the
//! embedded default (simulated KITTI-like, CrashD-like and Waymo-like sets) or on real data; and `vfield bench
//! report DIR`, which writes the report from what the jobs (of any number of shards) wrote. `cargo xtask
//! bench-kitti` builds the release binary and runs this.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

pub mod data;
pub mod graph;
mod paired;
pub mod plan;
pub mod report;
mod reuse;
pub mod rows;

use plan::{Profile, Sources};
use rows::{ROWS, Row};

/// Arguments of `vfield bench`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub command: BenchCommand,
}

/// The benchmarks.
#[derive(Debug, clap::Subcommand)]
pub enum BenchCommand {
    /// The paper's Table 1 (PointPillars block): render the sets, train every row, learn the fields, attack,
    /// evaluate, report. Resumable: a rerun does nothing twice.
    Kitti(Box<KittiArgs>),
    /// Write report.md, metrics.json and figures/ from the jobs a run folder holds (the shards' merge).
    Report {
        /// The run folder.
        dir: PathBuf,
    },
}

/// Arguments of `vfield bench kitti`.
#[derive(Debug, clap::Args)]
pub struct KittiArgs {
    /// The run folder (created; a rerun continues it).
    #[arg(long, default_value = "bench-kitti")]
    pub out: PathBuf,
    /// `smoke` (a plumbing check of every job, about a minute), `default` (the table on the 2-core machine's
    /// scale: the learning check's recipe for every row) or `paper` (the kitti network and schedule, wgpu).
    #[arg(long, default_value = "default")]
    pub profile: String,
    /// Repeat every row with seeds 0..K (mean and std in the report).
    #[arg(long, default_value_t = 1)]
    pub seeds: u64,
    /// Rows, comma-separated (default: the table's): no-augm, no-obj-sampl, standard, l2, chamfer, generation,
    /// removal, vfield, sn, vfield-sn, no-learn; and, only when named, vfield-pool (3D-VField with one bank pooled
    /// from every seed's; --seeds 2 or more).
    #[arg(long, value_delimiter = ',')]
    pub rows: Option<Vec<String>>,
    /// Independent jobs run side by side.
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Run only shard `i/K` of the jobs (then `vfield bench report DIR`). Without it, Slurm array tasks
    /// (`SLURM_ARRAY_TASK_ID` / `SLURM_ARRAY_TASK_COUNT`) and Kubernetes Indexed Jobs (`JOB_COMPLETION_INDEX`
    /// with `--shard-count`) give the shard.
    #[arg(long)]
    pub shard: Option<String>,
    /// The number of shards when the index comes from `JOB_COMPLETION_INDEX`.
    #[arg(long)]
    pub shard_count: Option<usize>,
    /// Run only these jobs (comma-separated names, as `--dry-run` lists them) and the jobs they need, e.g.
    /// `--only eval-vfield-s2` for one seed of one row; with `--shard`, only this shard's part of them.
    #[arg(long, value_delimiter = ',')]
    pub only: Option<Vec<String>>,
    /// How long a shard waits for a job of another shard it needs, seconds.
    #[arg(long, default_value_t = 7 * 24 * 3600)]
    pub wait_s: u64,
    /// A KITTI root (with `training/` and `ImageSets/train.txt`, `val.txt`) in place of the KITTI-like set.
    #[arg(long)]
    pub kitti: Option<PathBuf>,
    /// A Waymo KITTI-format root in place of the Waymo-like set.
    #[arg(long)]
    pub waymo: Option<PathBuf>,
    /// A CrashD set in place of the CrashD-like set: its native layout (one root of class folders; converted by a
    /// job, `vfield convert crashd`), or the KITTI layout (`training/label_2`, class-folder split files in
    /// `ImageSets/`).
    #[arg(long)]
    pub crashd: Option<PathBuf>,
    /// Scenes of the CrashD-like set in place of the profile's (each a damaged scene and its clean twin). A scene
    /// is rendered from the seed and its index, so a larger set holds the profile's set as its first scenes.
    #[arg(long)]
    pub crashd_scenes: Option<usize>,
    /// Frames of the Waymo-like set in place of the profile's.
    #[arg(long)]
    pub waymo_frames: Option<usize>,
    /// Another run folder whose done jobs this run takes where their fingerprints are this run's: hard links
    /// (copies across file systems), so a run with larger test sets or more rows retrains nothing it has.
    #[arg(long)]
    pub reuse: Option<PathBuf>,
    /// Backend of every step (default: the profile's).
    #[arg(long)]
    pub device: Option<String>,
    /// Print the jobs and exit.
    #[arg(long)]
    pub dry_run: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// What a run folder is: the profile, seeds, rows and sources every shard of it must agree on (`bench.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// The profile's sizes.
    pub profile: Profile,
    /// Seeds 0..K.
    pub seeds: u64,
    /// Row ids.
    pub row_ids: Vec<String>,
    /// The datasets' sources.
    pub sources: Sources,
    /// The rows (from `row_ids`).
    #[serde(skip)]
    pub rows: Vec<Row>,
}

impl Plan {
    fn resolve(mut self) -> Result<Self> {
        self.rows = self.row_ids.iter().map(|r| rows::row(r)).collect::<Result<_>>()?;
        Ok(self)
    }

    /// The plan of a run folder.
    ///
    /// # Errors
    /// No `bench.json` there, or one that does not parse.
    pub fn read(root: &Path) -> Result<Self> {
        let path = root.join("bench.json");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {} (is it a `vfield bench kitti` folder?)", path.display()))?;
        let p: Self = serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
        p.resolve()
    }
}

fn absolute(p: &Option<PathBuf>) -> Result<Option<PathBuf>> {
    p.as_ref().map(|p| std::fs::canonicalize(p).with_context(|| format!("{}: no such folder", p.display()))).transpose()
}

/// Refuses a benchmark whose backend this `vfield` was built without, before any job runs: the data jobs would
/// run, and the first training fail.
fn compiled_in(profile: &Profile, available: &[&str]) -> Result<()> {
    let device = profile.device.as_str();
    if available.contains(&device) {
        return Ok(());
    }
    let feature = match device {
        "wgpu" => {
            " (on a GPU machine `wgpu-fusion`: `cargo build --release -p vfield-cli --features wgpu-fusion`; \
                   `cargo xtask bench-kitti` builds it so when the profile or --device asks for wgpu)"
        }
        "cpu" => " (`--features cpu`)",
        _ => "",
    };
    bail!(
        "the {} profile runs every step on `{device}`, which this vfield was not built with (it has: {}); build \
         it with that backend{feature} or give --device",
        profile.name,
        available.join(", ")
    )
}

pub fn run(a: &Args) -> Result<()> {
    match &a.command {
        BenchCommand::Kitti(k) => kitti(k),
        BenchCommand::Report { dir } => {
            let plan = Plan::read(dir)?;
            let path = report::write(dir, &plan)?;
            println!("report: {}", path.display());
            Ok(())
        }
    }
}

/// The profile of a run: the named one with the sizes and backend the flags give.
fn profile_of(a: &KittiArgs) -> Result<Profile> {
    let mut profile = Profile::named(&a.profile)?;
    if let Some(d) = &a.device {
        profile.device.clone_from(d);
    }
    for (flag, size, given, field) in [
        ("--crashd-scenes", a.crashd_scenes, &a.crashd, &mut profile.crashd_scenes),
        ("--waymo-frames", a.waymo_frames, &a.waymo, &mut profile.waymo_frames),
    ] {
        let Some(n) = size else { continue };
        if n == 0 {
            bail!("{flag} needs at least 1");
        }
        if let Some(g) = given {
            bail!("{flag} sizes a simulated set, but that set is given ({}): give one or the other", g.display());
        }
        *field = n;
    }
    Ok(profile)
}

fn kitti(a: &KittiArgs) -> Result<()> {
    let profile = profile_of(a)?;
    if a.seeds == 0 {
        bail!("--seeds needs at least 1");
    }
    if a.jobs == 0 {
        bail!("--jobs needs at least 1");
    }
    let row_ids: Vec<String> = match &a.rows {
        Some(r) => canonical_rows(r.clone()),
        None => ROWS.iter().map(|r| r.id.to_string()).collect(),
    };
    let crashd = absolute(&a.crashd)?;
    let crashd_native = match &crashd {
        Some(c) => {
            crashd_io::layout::detect_layout(c).with_context(|| format!("--crashd {}", c.display()))?
                == crashd_io::layout::Layout::Crashd
        }
        None => false,
    };
    let sources = Sources { kitti: absolute(&a.kitti)?, waymo: absolute(&a.waymo)?, crashd, crashd_native };
    let plan = Plan { profile, seeds: a.seeds, row_ids, sources, rows: Vec::new() }.resolve()?;
    let jobs = plan::jobs(&plan.profile, &plan.sources, &plan.rows, plan.seeds)?;
    let shard = super::learn::shard_from(a.shard.as_deref(), a.shard_count, &|k| std::env::var(k).ok())?;
    let mut mine = graph::shard_of(&jobs, shard);
    let selected = a.only.as_deref().map(|names| graph::needed_by(&jobs, names)).transpose()?;
    if let Some(sel) = &selected {
        mine.retain(|j| sel.contains(j));
    }
    if a.dry_run {
        let fps = graph::fingerprints(&jobs)?;
        for j in &jobs {
            let tag = match &selected {
                Some(sel) if !sel.contains(&j.name) => " (not selected)",
                _ if !mine.contains(&j.name) => " (another shard)",
                _ => "",
            };
            println!("{} {}{tag}  <- {}", fps[&j.name], j.name, j.deps.join(", "));
        }
        return Ok(());
    }
    compiled_in(&plan.profile, &vfield_detect::run::device::available())?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let root = std::fs::canonicalize(&a.out).with_context(|| format!("resolving {}", a.out.display()))?;
    // Every shard of a run folder must run the same benchmark: the profile, seeds and sources are fixed by the
    // first; the rows may grow (a later run adds rows and keeps what is done).
    let plan_path = root.join("bench.json");
    let mut stored = plan.clone();
    if plan_path.is_file() {
        let old = Plan::read(&root)?;
        if old.profile != plan.profile || old.seeds != plan.seeds || old.sources != plan.sources {
            bail!(
                "{} holds a benchmark with another profile, set sizes, seed count or sources ({} profile, {} CrashD \
                 scenes, {} Waymo frames, {} seeds); give another --out, with `--reuse {}` to take the jobs it has \
                 done that this run needs",
                root.display(),
                old.profile.name,
                old.profile.crashd_scenes,
                old.profile.waymo_frames,
                old.seeds,
                root.display()
            );
        }
        stored.row_ids.extend(old.row_ids);
        stored.row_ids = canonical_rows(std::mem::take(&mut stored.row_ids));
    }
    crashd_io::write_atomic(&plan_path, serde_json::to_string_pretty(&stored)?.as_bytes())?;
    if let Some(from) = &a.reuse {
        let from =
            std::fs::canonicalize(from).with_context(|| format!("--reuse {}: no such folder", from.display()))?;
        if from == root {
            bail!("--reuse {} is the run folder itself", from.display());
        }
        let linked = reuse::link_done(&root, &from, &jobs, &mine)?;
        println!("{} done jobs taken from {}", linked.len(), from.display());
    }
    let exe = std::env::current_exe().context("locating the vfield executable")?;
    let opts = graph::RunOptions { exe, parallel: a.jobs, wait_s: a.wait_s, quiet: a.quiet };
    let t = std::time::Instant::now();
    let outcome = graph::run(&root, &jobs, &mine, &opts)?;
    println!(
        "{} jobs run, {} reused, {} failed, {} skipped in {:.0} s",
        outcome.ran.len(),
        outcome.reused.len(),
        outcome.failed.len(),
        outcome.skipped.len(),
        t.elapsed().as_secs_f64()
    );
    if !outcome.failed.is_empty() {
        for (j, e) in &outcome.failed {
            eprintln!("failed: {j}: {e}");
        }
        bail!("{} job(s) failed; a rerun continues from what is done", outcome.failed.len());
    }
    if selected.is_some() {
        println!(
            "the selected jobs are done; `vfield bench report {}` writes the report when every job is",
            root.display()
        );
        return Ok(());
    }
    if shard.is_some_and(|s| s.count > 1) {
        println!("shard done; when every shard is, `vfield bench report {}` writes the report", root.display());
        return Ok(());
    }
    let stored = stored.resolve()?;
    let path = report::write(&root, &stored)?;
    println!("report: {}", path.display());
    Ok(())
}

/// Row ids in Table 1's order (`rows::ROWS`, then `rows::EXTRA_ROWS`), each once, whatever order `--rows` named
/// them in: the report and `bench.json` list rows in that order. Unknown ids come first, for `Plan::resolve` to
/// refuse.
fn canonical_rows(mut ids: Vec<String>) -> Vec<String> {
    ids.sort_by_key(|id| rows::known_rows().position(|r| r.id == id.as_str()));
    ids.dedup();
    ids
}

#[cfg(test)]
mod row_order_tests {
    use super::canonical_rows;

    #[test]
    fn rows_take_table_ones_order_and_appear_once() {
        let given =
            ["l2", "vfield-pool", "standard", "removal", "no-augm", "l2", "vfield-sn"].map(String::from).to_vec();
        assert_eq!(canonical_rows(given), ["no-augm", "standard", "l2", "removal", "vfield-sn", "vfield-pool"]);
        let unknown = ["vfield", "nonsense"].map(String::from).to_vec();
        assert_eq!(canonical_rows(unknown), ["nonsense", "vfield"]);
    }
}

#[cfg(test)]
mod device_tests {
    use super::{Profile, compiled_in};

    #[test]
    fn a_profile_whose_backend_is_not_built_in_is_refused_with_the_feature_to_build() {
        let paper = Profile::named("paper").expect("paper profile");
        let err = compiled_in(&paper, &["flex"]).expect_err("paper on a flex-only build").to_string();
        assert!(err.contains("paper profile") && err.contains("`wgpu`") && err.contains("it has: flex"), "{err}");
        assert!(err.contains("--features wgpu-fusion"), "{err}");
        compiled_in(&paper, &["flex", "wgpu"]).expect("paper where wgpu is built in");
        let default = Profile::named("default").expect("default profile");
        compiled_in(&default, &["flex"]).expect("the default profile runs on flex");
        let mut tpu = default;
        tpu.device = "tpu".into();
        let err = compiled_in(&tpu, &["flex", "wgpu"]).expect_err("an unknown backend").to_string();
        assert!(err.contains("`tpu`") && err.contains("it has: flex, wgpu"), "{err}");
    }
}

#[cfg(test)]
mod size_tests {
    #![allow(clippy::unwrap_used)]
    use clap::Parser;

    use super::{KittiArgs, Sources, graph, plan, profile_of};

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        k: KittiArgs,
    }

    fn args(extra: &[&str]) -> KittiArgs {
        Cli::try_parse_from(std::iter::once("kitti").chain(extra.iter().copied())).unwrap().k
    }

    #[test]
    fn the_test_sets_sizes_replace_the_profiles_and_change_only_what_reads_them() {
        let base = profile_of(&args(&[])).unwrap();
        let big = profile_of(&args(&["--crashd-scenes", "2400", "--waymo-frames", "900"])).unwrap();
        assert_eq!((base.crashd_scenes, base.waymo_frames), (600, 300));
        assert_eq!((big.crashd_scenes, big.waymo_frames), (2400, 900));
        assert_ne!(base, big, "a folder of the profile's sizes must refuse the larger ones (bench.json)");
        let err = profile_of(&args(&["--crashd-scenes", "0"])).unwrap_err().to_string();
        assert!(err.contains("--crashd-scenes needs at least 1"), "{err}");
        let tmp = tempfile::tempdir().unwrap();
        let given = tmp.path().display().to_string();
        let err = profile_of(&args(&["--waymo-frames", "10", "--waymo", &given])).unwrap_err().to_string();
        assert!(err.contains("that set is given"), "{err}");

        // Only the CrashD-like set is larger: its data job, the evaluations and paired differences that read it
        // and the SN rows (statistics of each target set) change; every training, field, bank and attack of
        // the other rows keeps its fingerprint, so `--reuse` takes them from a finished run.
        let crashd_only = profile_of(&args(&["--crashd-scenes", "2400"])).unwrap();
        let rows: Vec<super::Row> = super::ROWS.to_vec();
        let fp =
            |p: &plan::Profile| graph::fingerprints(&plan::jobs(p, &Sources::default(), &rows, 2).unwrap()).unwrap();
        let (a, b) = (fp(&base), fp(&crashd_only));
        assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
        let changed: Vec<&String> = a.keys().filter(|k| a[*k] != b[*k]).collect();
        assert!(changed.iter().any(|k| *k == "data-crashd"));
        for name in a.keys() {
            let reads_crashd = ["data-crashd", "sn-delta-crashd"].contains(&name.as_str())
                || name.starts_with("eval-")
                || name.starts_with("paired-")
                || name.contains("-crashd-s");
            assert_eq!(a[name] != b[name], reads_crashd, "{name}: changed with the CrashD-like set's size?");
        }
        for name in ["train-standard-s0", "train-vfield-s1", "bank-s0", "train-sn-s0", "asr-l2-s1", "data-waymo"] {
            assert!(a.contains_key(name) && !changed.contains(&&name.to_string()), "{name}");
        }
        for name in ["eval-standard-s0", "eval-vfield-s1", "paired-vfield", "train-sn-crashd-s0"] {
            assert!(changed.contains(&&name.to_string()), "{name} did not change");
        }
    }
}
