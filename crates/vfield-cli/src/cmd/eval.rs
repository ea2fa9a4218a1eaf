//! `vfield eval`: KITTI-format ground truth and predictions (OpenPCDet / mmdetection3d output) -> AP R40 and R11
//! with the devkit's semantics, TP / FP / FN, optional ASR and group breakdown; Markdown, JSON, PNG, per-frame lists.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use vfield_eval::asr::{AsrSpec, attack_success_rate};
use vfield_eval::bootstrap::{
    BootstrapSpec, PairedMean, bootstrap, bootstrap_groups, bootstrap_pairs, bootstrap_pairs_groups, bootstrap_twins,
};
use vfield_eval::breakdown::{CrashdSplits, evaluate_groups};
use vfield_eval::config::{class_specs, parse_score_threshold};
use vfield_eval::counts::{TABLE12_IOUS, tp_fp_fn};
use vfield_eval::dataset::{Loaded, TwoD, load_kitti_dirs_with};
use vfield_eval::diagnose::{MatchSpec, diagnose, markdown};
use vfield_eval::{ClassSpec, Difficulty, EvalConfig, Metric, PreparedFrames, report};

/// Arguments of `vfield eval`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Ground truth: the KITTI `label_2/` folder (one `ID.txt` per frame), or the `training/` folder or the dataset
    /// root above it (what `vfield train` and `predict` take).
    #[arg(long)]
    pub gt: PathBuf,
    /// Prediction directory (KITTI format with a 16th score column); a missing file means no detections.
    #[arg(long)]
    pub pred: PathBuf,
    /// Split file with one frame id per line, or a split name (`val`) of the dataset root's `ImageSets/` (default:
    /// every ground-truth file).
    #[arg(long)]
    pub split: Option<PathBuf>,
    /// Classes to evaluate, comma-separated.
    #[arg(long, default_value = "Car,Pedestrian,Cyclist", value_delimiter = ',')]
    pub classes: Vec<String>,
    /// BEV / 3D IoU thresholds per class, e.g. `Car=0.5,Cyclist=0.25` (default: Car 0.7, others 0.5; the 2D and
    /// AOS thresholds stay at the devkit's 0.7 / 0.5, as in its loose setting).
    #[arg(long)]
    pub iou: Option<String>,
    /// Metrics, comma-separated from 2d, bev, 3d, aos (default: all that the data allows).
    #[arg(long, value_delimiter = ',')]
    pub metrics: Option<Vec<String>>,
    /// Difficulties, comma-separated from easy, moderate, hard, all, visible (the out-of-domain protocol:
    /// truncation <= 0.5) and range bins like 0-20m, 40m+ (default: easy, moderate, hard, all, 0-20m, 20-40m,
    /// 40m+ with 2D boxes; all, visible and the bins without).
    #[arg(long, value_delimiter = ',')]
    pub difficulties: Option<Vec<String>>,
    /// Ignore the 2D boxes of the files (data without images: CrashD, simulator sets).
    #[arg(long)]
    pub no_2d: bool,
    /// Write the JSON metrics here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write PR-curve PNGs into this directory.
    #[arg(long)]
    pub plots: Option<PathBuf>,
    /// Write the Markdown report here (it is printed in any case).
    #[arg(long)]
    pub markdown: Option<PathBuf>,
    /// Write per-frame TP / FP / FN lists (JSON lines; 3D overlap, moderate, or visible without 2D boxes) here.
    #[arg(long)]
    pub per_frame: Option<PathBuf>,
    /// Score threshold of the TP / FP / FN counts and the per-frame lists (a finite number).
    #[arg(long, default_value_t = 0.0, value_parser = parse_score_threshold)]
    pub count_score: f64,
    /// Group file: `ID GROUP [GROUP...]` per line (e.g. CrashD `normal/clean normal/linear/light/clean`); every
    /// group is evaluated on its own and reported.
    #[arg(long)]
    pub groups: Option<PathBuf>,
    /// The `ImageSets/` folder of a CrashD set in the KITTI layout (`vfield sim crashd`'s `kitti/ImageSets`):
    /// the groups come from its class-folder split files (`21_linear_unusual_hard.txt`, `clean_ex21.txt`)
    /// instead of a `--groups` file.
    #[arg(long, conflicts_with = "groups")]
    pub crashd_splits: Option<PathBuf>,
    /// Write the per-group metrics here (`{"GROUP": {"frames": .., "metrics": [..]}, ...}`).
    #[arg(long)]
    pub groups_json: Option<PathBuf>,
    /// Predictions on the deformed input (same frame ids, same ground truth): report the ASR of `--pred` vs these.
    #[arg(long)]
    pub asr_pred: Option<PathBuf>,
    /// Score threshold of the ASR ("found" needs a score above it; a finite number).
    #[arg(long, default_value_t = 0.1, value_parser = parse_score_threshold)]
    pub asr_score: f64,
    /// Report where the 3D AP goes, per class: the box errors of matched detections (score >= 0.3, BEV centres
    /// within 1 m), parameter by parameter, and the BEV / 3D AP with each parameter group of the matched
    /// detections replaced by the ground truth's (moderate with 2D boxes, "visible" without).
    #[arg(long)]
    pub box_errors: bool,
    /// Write the box errors and oracle APs as JSON here (implies `--box-errors`):
    /// `{"match": {max_center_m, min_score}, "classes": [{errors, difficulty, iou, oracles}, ..]}`, one entry per
    /// class, errors in metres (radians for the yaw), APs in percent, `null` where no pair was matched.
    #[arg(long)]
    pub box_errors_json: Option<PathBuf>,
    /// Bootstrap intervals of every AP over frames with this many resamples (0: none; 1000 is the report's).
    #[arg(long, default_value_t = 0)]
    pub bootstrap: usize,
    /// Seed of the bootstrap's draws.
    #[arg(long, default_value_t = 0)]
    pub bootstrap_seed: u64,
    /// Coverage of the bootstrap intervals, in (0, 1).
    #[arg(long, default_value_t = 0.95)]
    pub confidence: f64,
    /// Another detector's predictions of the same frames (repeatable): with `--bootstrap`, each one's AP
    /// intervals and its paired difference to `--pred` (the same resampled frames for both).
    #[arg(long)]
    pub compare: Vec<PathBuf>,
    /// A pair of detectors' predictions of the same frames, `BASE OTHER` (repeatable: one pair per training seed):
    /// with `--bootstrap`, the mean over pairs of OTHER's AP minus BASE's and its interval over frames, every set
    /// resampled with the same draws (per group too with `--groups` / `--crashd-splits`). The interval is the test
    /// set's sampling of a difference between two recipes; the seeds' spread is the training's.
    #[arg(long, num_args = 2, value_names = ["BASE", "OTHER"])]
    pub pair: Vec<PathBuf>,
    /// Write the `--pair` differences as JSON here:
    /// `{"pairs": [[BASE, OTHER], ..], "all": {frames, pairs, spec, rows}, "groups": {"GROUP": {..}, ..}}`.
    #[arg(long, requires = "pair")]
    pub pairs_json: Option<PathBuf>,
    /// Print only the timing and the output paths, not the tables.
    #[arg(long)]
    pub quiet: bool,
    /// The paper's transfer protocol for Waymo data (with `vfield predict --transfer`): only the ground truth and
    /// predictions whose LiDAR box centre lies in the transform's crop (x in [0, 70] m, |y| <= 40 m) count, each
    /// frame's calibration read from the `calib/` folder beside the label folder. Give `--iou Car=0.5` for the
    /// paper's Waymo column.
    #[arg(long)]
    pub transfer: bool,
}

fn classes(a: &Args) -> Result<Vec<ClassSpec>> {
    class_specs(&a.classes, a.iou.as_deref()).map_err(anyhow::Error::msg)
}

fn config(a: &Args, with_2d: bool) -> Result<EvalConfig> {
    let classes = classes(a)?;
    let mut cfg = if with_2d { EvalConfig::kitti(classes) } else { EvalConfig::without_2d(classes) };
    if let Some(ms) = &a.metrics {
        cfg.metrics = ms
            .iter()
            .map(|m| Metric::parse(m).with_context(|| format!("--metrics: unknown metric {m:?}")))
            .collect::<Result<_>>()?;
    }
    if let Some(ds) = &a.difficulties {
        cfg.difficulties = ds
            .iter()
            .map(|d| Difficulty::parse(d).with_context(|| format!("--difficulties: unknown difficulty {d:?}")))
            .collect::<Result<_>>()?;
    }
    Ok(cfg)
}

fn bootstrap_spec(a: &Args) -> BootstrapSpec {
    BootstrapSpec { resamples: a.bootstrap, confidence: a.confidence, seed: a.bootstrap_seed }
}

/// `--pred` and each `--compare`, as the reports name them.
fn set_names(a: &Args) -> Vec<String> {
    std::iter::once(&a.pred).chain(&a.compare).map(|p| format!("`{}`", p.display())).collect()
}

/// The damage effect, paired by twin scene, per fine CrashD group and per car kind.
fn twin_report(
    a: &Args,
    splits: &CrashdSplits,
    prepared: &PreparedFrames<'_>,
    cfg: &EvalConfig,
    difficulty: Difficulty,
) -> Result<String> {
    let index: BTreeMap<&str, usize> = prepared.frames.iter().enumerate().map(|(k, f)| (f.id.as_str(), k)).collect();
    let mut groups: BTreeMap<String, Vec<(usize, usize)>> = BTreeMap::new();
    // The error names both split files.
    for (group, pairs) in splits.twins().context("--crashd-splits")? {
        let idx: Vec<(usize, usize)> =
            pairs.iter().filter_map(|(c, d)| Some((*index.get(c.as_str())?, *index.get(d.as_str())?))).collect();
        if idx.is_empty() {
            continue;
        }
        let kind = group.split('/').next().unwrap_or_default().to_string();
        groups.entry(kind).or_default().extend(&idx);
        groups.insert(group, idx);
    }
    let mut twins = BTreeMap::new();
    for (g, pairs) in &groups {
        twins.insert(g.clone(), bootstrap_twins(prepared, pairs, cfg, &bootstrap_spec(a))?);
    }
    let mut md = String::new();
    for c in &cfg.classes {
        md.push_str(&report::twins_markdown(&twins, &c.name, Metric::Box3d, difficulty));
    }
    Ok(md)
}

/// `ID GROUP...` lines -> id -> groups; a repeated id is refused, naming both lines.
fn read_groups(path: &Path) -> Result<BTreeMap<String, Vec<String>>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut out = BTreeMap::new();
    let mut first_line: BTreeMap<&str, usize> = BTreeMap::new();
    for (k, line) in text.lines().enumerate() {
        let mut it = line.split_whitespace();
        let Some(id) = it.next() else { continue };
        let groups: Vec<String> = it.map(str::to_string).collect();
        if groups.is_empty() {
            bail!("{}:{}: expected `ID GROUP [GROUP...]`", path.display(), k + 1);
        }
        if let Some(first) = first_line.insert(id, k + 1) {
            bail!("{}:{}: frame id {id:?} repeats line {first}", path.display(), k + 1);
        }
        out.insert(id.to_string(), groups);
    }
    Ok(out)
}

/// Prints what loading found besides the frames: how `--gt` was understood, the readers' warnings, predictions
/// without ground truth.
fn print_findings(loaded: &vfield_eval::dataset::Loaded, pred: &Path) {
    if let Some(note) = &loaded.gt.note {
        eprintln!("{note}");
    }
    if let Some(split) = &loaded.split {
        eprintln!("split: {}", split.display());
    }
    for w in &loaded.warnings {
        eprintln!("warning: {w}");
    }
    let orphans = &loaded.predictions_without_gt;
    if let Some(first) = orphans.first() {
        eprintln!(
            "warning: {} prediction file(s) in {} have no ground truth in {} and are not evaluated, e.g. {first}.txt",
            orphans.len(),
            pred.display(),
            loaded.gt.labels.display()
        );
    }
}

/// Other detectors' predictions of `loaded`'s frames (`--compare`, `--pair`), each frame with `loaded`'s groups;
/// their readers' warnings printed under `flag`.
fn load_others(
    flag: &str,
    dirs: &[PathBuf],
    loaded: &Loaded,
    load: &dyn Fn(&Path) -> Result<Loaded>,
) -> Result<Vec<Vec<vfield_eval::EvalFrame>>> {
    dirs.iter()
        .map(|dir| {
            let other = load(dir).with_context(|| format!("{flag} {}", dir.display()))?;
            for w in &other.warnings {
                eprintln!("warning: {flag} {}: {w}", dir.display());
            }
            let mut frames = other.frames;
            for (f, base) in frames.iter_mut().zip(&loaded.frames) {
                f.groups.clone_from(&base.groups);
            }
            Ok(frames)
        })
        .collect()
}

/// `--pair BASE OTHER ...`: the mean paired difference over the pairs, on all frames and per group; its Markdown
/// and JSON.
fn pairs_report(
    a: &Args,
    loaded: &Loaded,
    load: &dyn Fn(&Path) -> Result<Loaded>,
    cfg: &EvalConfig,
    with_2d: bool,
    grouped: bool,
) -> Result<(String, String)> {
    if a.bootstrap == 0 {
        bail!("--pair needs --bootstrap N (the paired differences are bootstrap intervals; 1000 is usual)");
    }
    let sets = load_others("--pair", &a.pair, loaded, load)?;
    let prepared: Vec<PreparedFrames<'_>> = sets.iter().map(|f| PreparedFrames::new(f, with_2d)).collect();
    let pairs: Vec<(&PreparedFrames<'_>, &PreparedFrames<'_>)> =
        prepared.chunks_exact(2).map(|p| (&p[0], &p[1])).collect();
    let t = Instant::now();
    let all = bootstrap_pairs(&pairs, None, cfg, &bootstrap_spec(a))?;
    let by_group = if grouped { bootstrap_pairs_groups(&pairs, cfg, &bootstrap_spec(a))? } else { BTreeMap::new() };
    eprintln!(
        "paired differences: {} pairs, {} resamples in {:.3} s",
        pairs.len(),
        a.bootstrap,
        t.elapsed().as_secs_f64()
    );
    let names: Vec<[String; 2]> =
        a.pair.chunks_exact(2).map(|p| [p[0].display().to_string(), p[1].display().to_string()]).collect();
    let mut md = format!(
        "**Paired differences** (mean over {} pairs of OTHER minus BASE; {:.0} % interval over {} resamples of the frames)\n\n",
        pairs.len(),
        100.0 * a.confidence,
        a.bootstrap
    );
    md.push_str(
        "| group | class | metric | difficulty | AP R40 | interval | excludes 0 |\n|---|---|---|---|---:|---|---|\n",
    );
    let mut table = |group: &str, p: &PairedMean| {
        for r in &p.rows {
            md.push_str(&format!(
                "| {group} | {} | {} | {} | {:+.2} | [{:+.2}, {:+.2}] | {} |\n",
                r.class,
                r.metric.name(),
                r.difficulty.name(),
                r.ap_r40,
                r.ap_r40_ci.lo,
                r.ap_r40_ci.hi,
                if r.ap_r40_ci.excludes(0.0) { "yes" } else { "no" }
            ));
        }
    };
    table("all", &all);
    for (g, p) in &by_group {
        table(g, p);
    }
    md.push('\n');
    let json = serde_json::to_string_pretty(&serde_json::json!({ "pairs": names, "all": all, "groups": by_group }))
        .context("serialising the paired differences")?;
    Ok((md, json))
}

/// Runs the evaluation.
///
/// # Errors
/// Unreadable or malformed inputs (naming file:line), nothing to evaluate (no frame, an empty split, no prediction
/// file for any frame), a `--gt` that is no label folder (naming the one to give), an unusable configuration
/// (a class or `--iou` class given twice), failing writes.
pub fn run(a: &Args) -> Result<()> {
    let t0 = Instant::now();
    let two_d = if a.no_2d { TwoD::No } else { TwoD::Auto };
    let transfer = a.transfer.then(crashd_io::waymo::TransferTransform::default);
    let load = |pred: &Path| -> Result<Loaded> {
        Ok(load_kitti_dirs_with(&a.gt, pred, a.split.as_deref(), two_d, transfer.as_ref())?)
    };
    let mut loaded = load(&a.pred)?;
    print_findings(&loaded, &a.pred);
    let splits = match &a.crashd_splits {
        Some(d) => Some(CrashdSplits::read(d).with_context(|| format!("--crashd-splits {}", d.display()))?),
        None => None,
    };
    let groups = match (&a.groups, &splits) {
        (Some(g), _) => Some(read_groups(g)?),
        (None, Some(s)) => Some(s.groups()),
        (None, None) => None,
    };
    if let Some(groups) = &groups {
        for f in &mut loaded.frames {
            f.groups = groups.get(&f.id).cloned().unwrap_or_default();
        }
    }
    let t_load = t0.elapsed().as_secs_f64();
    let cfg = config(a, loaded.with_2d)?;
    let t1 = Instant::now();
    let with_2d = cfg.metrics.iter().any(|m| m.needs_2d());
    let prepared = PreparedFrames::new(&loaded.frames, with_2d);
    let evaluation = prepared.evaluate(None, &cfg)?;
    let t_eval = t1.elapsed().as_secs_f64();
    if !a.compare.is_empty() && a.bootstrap == 0 {
        bail!("--compare needs --bootstrap N (the paired differences are bootstrap intervals; 1000 is usual)");
    }
    let compared = load_others("--compare", &a.compare, &loaded, &load)?;
    let others: Vec<PreparedFrames<'_>> = compared.iter().map(|f| PreparedFrames::new(f, with_2d)).collect();
    let sets: Vec<&PreparedFrames<'_>> = std::iter::once(&prepared).chain(&others).collect();

    let mut md = String::new();
    let orphans = match loaded.predictions_without_gt.len() {
        0 => String::new(),
        n => format!(" {n} prediction file(s) without ground truth (not evaluated)."),
    };
    md.push_str(&format!(
        "# vfield eval\n\nGround truth `{}`, predictions `{}`: {} frames, {} without a prediction file (no detections).{orphans}{}\n\n",
        loaded.gt.labels.display(),
        a.pred.display(),
        loaded.frames.len(),
        loaded.missing_predictions.len(),
        if loaded.with_2d { "" } else { " No 2D boxes: BEV / 3D only, difficulties \"all\", \"visible\" (the out-of-domain protocol) and range bins." }
    ));
    md.push_str(&report::markdown(&evaluation));
    md.push('\n');
    let boot = if a.bootstrap > 0 {
        let t = Instant::now();
        let b = bootstrap(&sets, None, &cfg, &bootstrap_spec(a))?;
        md.push_str(&report::bootstrap_markdown(&b, &set_names(a)));
        eprintln!("bootstrap: {} resamples in {:.3} s", a.bootstrap, t.elapsed().as_secs_f64());
        Some(b)
    } else {
        None
    };

    // TP / FP / FN at IoU 0.1 / 0.5 / 0.7 on the 3D overlap (supp. Table 12).
    // Without 2D boxes: the out-of-domain protocol's `visible` (docs/EVALUATION.md).
    let count_difficulty = if loaded.with_2d { Difficulty::Moderate } else { Difficulty::Visible };
    let mut counts = Vec::new();
    for c in &cfg.classes {
        let rows = tp_fp_fn(&prepared, None, c, count_difficulty, Metric::Box3d, &TABLE12_IOUS, a.count_score);
        counts.push((String::new(), rows));
    }
    md.push_str(&report::counts_markdown(&counts));

    if let Some(path) = &a.per_frame {
        let mut lines = String::new();
        for c in &cfg.classes {
            let (asg, _) = prepared.assignments(None, c, count_difficulty, Metric::Box3d, c.iou_3d, a.count_score);
            lines.push_str(&report::per_frame_lines(
                &loaded.frames,
                &asg,
                &c.name,
                Metric::Box3d,
                count_difficulty,
                c.iou_3d,
                a.count_score,
            ));
        }
        report::write_text(path, &lines)?;
        eprintln!("per-frame TP/FP/FN lists: {}", path.display());
    }

    if groups.is_some() {
        let groups = evaluate_groups(&prepared, &cfg)?;
        let group_difficulty = count_difficulty;
        for c in &cfg.classes {
            md.push_str(&report::crashd_markdown(&groups, &c.name, Metric::Box3d, group_difficulty));
        }
        md.push_str("**Per group** (3D AP R40 / R11, difficulty ");
        md.push_str(&group_difficulty.name());
        md.push_str(")\n\n| group | frames | class | AP R40 | AP R11 | GT |\n|---|---|---|---|---|---|\n");
        for (g, e) in &groups {
            for c in &cfg.classes {
                if let Some(r) = e.get(&c.name, Metric::Box3d, group_difficulty) {
                    md.push_str(&format!(
                        "| {g} | {} | {} | {:.2} | {:.2} | {} |\n",
                        e.frames, c.name, r.ap_r40, r.ap_r11, r.num_gt
                    ));
                }
            }
        }
        md.push('\n');
        let group_boot = if a.bootstrap > 0 {
            let b = bootstrap_groups(&sets, &cfg, &bootstrap_spec(a))?;
            for c in &cfg.classes {
                md.push_str(&report::bootstrap_groups_markdown(
                    &b,
                    &set_names(a),
                    &c.name,
                    Metric::Box3d,
                    group_difficulty,
                ));
            }
            Some(b)
        } else {
            None
        };
        if let (true, Some(splits)) = (a.bootstrap > 0, &splits) {
            // A set whose classes do not pair line by line (frames without a twin) still has its groups.
            match twin_report(a, splits, &prepared, &cfg, group_difficulty) {
                Ok(t) => md.push_str(&t),
                Err(e) => eprintln!("warning: no damage effect paired by scene: {e:#}"),
            }
        }
        if let Some(path) = &a.groups_json {
            // Per group: its frames and metrics, its TP / FP / FN at each class's 3D IoU (supp. Table 11's
            // counts), and with --bootstrap the intervals of the first prediction set.
            let mut out = serde_json::Map::new();
            for (g, idx) in vfield_eval::breakdown::group_indices(&loaded.frames) {
                let Some(e) = groups.get(&g) else { continue };
                let mut v = serde_json::to_value(e).context("serialising groups")?;
                let counts: Vec<_> = cfg
                    .classes
                    .iter()
                    .flat_map(|c| {
                        tp_fp_fn(&prepared, Some(&idx), c, group_difficulty, Metric::Box3d, &[c.iou_3d], a.count_score)
                    })
                    .collect();
                v["counts"] = serde_json::to_value(&counts).context("serialising counts")?;
                if let Some(b) = group_boot.as_ref().and_then(|b| b.get(&g)) {
                    v["bootstrap"] = serde_json::to_value(&b.sets[0]).context("serialising intervals")?;
                }
                out.insert(g, v);
            }
            let json = serde_json::to_string_pretty(&out).context("serialising groups")?;
            report::write_text(path, &json)?;
            eprintln!("per-group JSON: {}", path.display());
        }
    }

    if a.box_errors || a.box_errors_json.is_some() {
        let mut diagnoses = Vec::new();
        for c in &cfg.classes {
            let spec = MatchSpec::new(&c.name);
            let d = diagnose(&loaded.frames, c, count_difficulty, &spec)
                .with_context(|| format!("box errors of {}", c.name))?;
            md.push_str(&markdown(&d, &spec));
            diagnoses.push(d);
        }
        if let Some(path) = &a.box_errors_json {
            let spec = MatchSpec::new("");
            let value = serde_json::json!({
                "match": { "max_center_m": spec.max_center_m, "min_score": spec.min_score },
                "classes": diagnoses,
            });
            let json = serde_json::to_string_pretty(&value).context("serialising the box errors")?;
            report::write_text(path, &json)?;
            eprintln!("box errors JSON: {}", path.display());
        }
    }

    if let Some(deformed_dir) = &a.asr_pred {
        let deformed = load(deformed_dir).with_context(|| format!("--asr-pred {}", deformed_dir.display()))?;
        if let Some(first) = deformed.predictions_without_gt.first() {
            eprintln!(
                "warning: {} prediction file(s) in {} have no ground truth and are not evaluated, e.g. {first}.txt",
                deformed.predictions_without_gt.len(),
                deformed_dir.display()
            );
        }
        for c in &cfg.classes {
            let spec = AsrSpec { class: c.name.clone(), iou_3d: 0.7, score_threshold: a.asr_score };
            let r = attack_success_rate(&loaded.frames, &deformed.frames, &spec)?;
            md.push_str(&format!("{}\n\n", r.definition()));
        }
    }

    if !a.pair.is_empty() {
        let (pair_md, json) = pairs_report(a, &loaded, &load, &cfg, with_2d, groups.is_some())?;
        md.push_str(&pair_md);
        if let Some(path) = &a.pairs_json {
            report::write_text(path, &json)?;
            eprintln!("paired differences JSON: {}", path.display());
        }
    }

    if !a.quiet {
        print!("{md}");
    }
    if let Some(path) = &a.markdown {
        report::write_text(path, &md)?;
        eprintln!("report: {}", path.display());
    }
    if let Some(path) = &a.json {
        let json = match &boot {
            Some(b) => report::to_json_with_bootstrap(&evaluation, b)?,
            None => report::to_json(&evaluation)?,
        };
        report::write_text(path, &json)?;
        eprintln!("metrics JSON: {}", path.display());
    }
    if let Some(dir) = &a.plots {
        let written = write_pr_curves(&evaluation, dir)?;
        eprintln!("PR curves: {} PNGs in {}", written.len(), dir.display());
    }
    if !loaded.missing_predictions.is_empty() {
        eprintln!(
            "{} of {} frames have no prediction file (evaluated as no detections), e.g. {}",
            loaded.missing_predictions.len(),
            loaded.frames.len(),
            loaded.missing_predictions[0]
        );
    }
    eprintln!(
        "timing: load {t_load:.3} s, evaluate {t_eval:.3} s ({} frames, {} AP rows)",
        loaded.frames.len(),
        evaluation.rows.len()
    );
    Ok(())
}

/// PR curves as PNG, one per class and metric, one line per difficulty: precision at the devkit's 41 recall
/// positions (x = i / 40, as the C++ devkit plots them), drawn by vfield-viz. Returns the paths written.
pub fn write_pr_curves(e: &vfield_eval::Evaluation, dir: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut keys: Vec<(String, Metric, f64)> = Vec::new();
    for r in &e.rows {
        if !keys.iter().any(|k| k.0 == r.class && k.1 == r.metric) {
            keys.push((r.class.clone(), r.metric, r.iou));
        }
    }
    let mut out = Vec::new();
    for (class, metric, iou) in keys {
        let curves: Vec<vfield_viz::Curve> = e
            .rows
            .iter()
            .filter(|r| r.class == class && r.metric == metric)
            .map(|r| vfield_viz::Curve {
                label: format!("{} (AP R40 {:.2})", r.difficulty.name(), r.ap_r40),
                points: pr_points(&r.precision),
            })
            .collect();
        let title = format!("{class} {} IoU {iou:.2}", metric.name());
        let img = vfield_viz::curve_figure(&title, "recall", "precision", &curves, 640, 460)?;
        let path = dir.join(format!("{}_{}_pr.png", class.to_ascii_lowercase(), metric.name()));
        img.save_png(&path)?;
        out.push(path);
    }
    Ok(out)
}

/// The devkit's sampled precisions as points: recall `i / (n - 1)` for the `n` samples.
pub fn pr_points(precision: &[f64]) -> Vec<(f64, f64)> {
    let last = precision.len().saturating_sub(1).max(1) as f64;
    precision.iter().enumerate().map(|(i, p)| (i as f64 / last, *p)).collect()
}
