//! The benchmark's report, from what the jobs wrote: `metrics.json` (one flat record per number), `report.md`
//! (shaped like the paper's Table 1, the paper's numbers beside ours, each row's difference to the standard row
//! paired over frames and over seeds, Table 5's ASRs, the domain gap, the CrashD breakdown with TP / FP / FN) and
//! `figures/` (out-of-domain AP per row with error bars, a car under a learned field, PR curves). It reads only
//! files, so `vfield bench report DIR` merges what the shards of a run wrote: [`collect`] reads them into
//! records, this module writes the report from the records.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::Serialize;

use super::Plan;
use super::plan::job_dir;
use super::rows::{Row, TABLE5};

mod collect;
pub use collect::collect;
use collect::simd_levels;

/// One number of the report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Record {
    /// Training row.
    pub row: String,
    /// Seed of the row's training (and of the fields it used).
    pub seed: u64,
    /// `kitti`, `crashd`, `waymo`.
    pub domain: String,
    /// A CrashD group (`normal/clean`, `rare/linear/hard/crash`), else empty.
    pub group: String,
    /// Class.
    pub class: String,
    /// `3d`, `bev`, `2d`, `aos`, `asr`, or `train_loss` (the last epoch's loss, in `ap_r40`).
    pub metric: String,
    /// IoU threshold (0 for the ASR).
    pub iou: f64,
    /// Difficulty (`moderate`, `visible`...), empty for the ASR.
    pub difficulty: String,
    /// AP R40 (the ASR for `asr`), percent.
    pub ap_r40: f64,
    /// AP R11 (`null` for the ASR).
    pub ap_r11: Option<f64>,
    /// Ground truth counted.
    pub num_gt: Option<u64>,
    /// The bootstrap interval of the AP R40 over frames, when computed.
    pub ci: Option<[f64; 2]>,
    /// TP / FP / FN at the class's IoU (CrashD groups).
    pub counts: Option<[u64; 3]>,
    /// For a difference to the standard row (metric `3d_minus_standard`): the seeds it averages (`seed` is then
    /// 0), its value the mean over seeds of the row's AP minus the standard row's of the same seed, its interval
    /// the paired bootstrap over frames.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub over_seeds: Option<u64>,
}

/// The metric of a record that is a difference to the standard row.
pub const MINUS_STANDARD: &str = "3d_minus_standard";

/// A column of Table 1: label, domain, group, metric, IoU, difficulty.
type Column = (&'static str, &'static str, &'static str, &'static str, f64, &'static str);

/// The columns of Table 1.
const COLUMNS: [Column; 9] = [
    ("easy", "kitti", "", "3d", 0.7, "easy"),
    ("mod.", "kitti", "", "3d", 0.7, "moderate"),
    ("hard", "kitti", "", "3d", 0.7, "hard"),
    ("ASR", "kitti", "", "asr", 0.0, ""),
    ("Waymo", "waymo", "", "3d", 0.5, "visible"),
    ("n. clean", "crashd", "normal/clean", "3d", 0.7, "visible"),
    ("n. crash", "crashd", "normal/crash", "3d", 0.7, "visible"),
    ("r. clean", "crashd", "rare/clean", "3d", 0.7, "visible"),
    ("r. crash", "crashd", "rare/crash", "3d", 0.7, "visible"),
];

/// Mean and sample standard deviation (0 for one value).
fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 { v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
    (m, var.sqrt())
}

/// The values of one cell over seeds, and the intervals when there is one seed.
fn cell<'a>(recs: &'a [Record], row: &str, col: &Column) -> Vec<&'a Record> {
    recs.iter()
        .filter(|r| {
            r.row == row
                && r.domain == col.1
                && r.group == col.2
                && r.metric == col.3
                && (r.metric == "asr" || ((r.iou - col.4).abs() < 1e-9 && r.difficulty == col.5))
                && r.class == "Car"
        })
        .collect()
}

/// A row's paired difference to the standard row in a column (its `3d` cell's figure), when computed.
fn paired<'a>(recs: &'a [Record], row: &str, col: &Column) -> Option<&'a Record> {
    recs.iter().find(|r| {
        r.row == row
            && r.metric == MINUS_STANDARD
            && col.3 == "3d"
            && r.domain == col.1
            && r.group == col.2
            && (r.iou - col.4).abs() < 1e-9
            && r.difficulty == col.5
            && r.class == "Car"
    })
}

/// Student's t quantile 0.975 with `df` degrees of freedom (the half-width of a 95 % interval of a mean, in its
/// standard errors); beyond 30 the first-order expansion z + (z^3 + z) / (4 df).
fn t975(df: usize) -> f64 {
    const T: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
        2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
    ];
    match df {
        0 => f64::INFINITY,
        1..=30 => T[df - 1],
        _ => 1.959_964 + 2.373 / df as f64,
    }
}

/// A row's AP minus the standard row's of the same seed in a column, at every seed where both are evaluated.
fn seed_differences(recs: &[Record], row: &str, col: &Column) -> Vec<f64> {
    let base = cell(recs, "standard", col);
    cell(recs, row, col)
        .iter()
        .filter_map(|r| base.iter().find(|b| b.seed == r.seed).map(|b| r.ap_r40 - b.ap_r40))
        .collect()
}

/// The cell of the seeds' paired table: the mean difference, its 95 % t interval over the seeds, the seeds at
/// which the row is ahead, and whether the interval excludes 0. `None` below two seeds.
fn over_seeds_cell(d: &[f64]) -> Option<(String, bool)> {
    if d.len() < 2 {
        return None;
    }
    let (m, sd) = mean_std(d);
    let half = t975(d.len() - 1) * sd / (d.len() as f64).sqrt();
    let ahead = d.iter().filter(|x| **x > 0.0).count();
    let called = m - half > 0.0 || m + half < 0.0;
    Some((format!("{m:+.2} [{:+.1}, {:+.1}] ({ahead}/{})", m - half, m + half, d.len()), called))
}

/// A cell's mean, spread, interval and text over its seeds (`c`, one record a seed): the seeds' std and mean ± std,
/// or for one seed half its bootstrap interval's width and that interval.
fn summary(c: &[&Record]) -> Option<Summary> {
    if c.is_empty() {
        return None;
    }
    let vals: Vec<f64> = c.iter().map(|r| r.ap_r40).collect();
    let (m, sd) = mean_std(&vals);
    if c.len() == 1 {
        let r = c[0];
        return Some(match r.ci {
            Some([lo, hi]) => Summary {
                mean: m,
                spread: 0.5 * (hi - lo),
                interval: Some((lo, hi)),
                text: format!("{m:.2} [{lo:.1}, {hi:.1}]"),
                seeds: 1,
            },
            None => Summary { mean: m, spread: 0.0, interval: None, text: format!("{m:.2}"), seeds: 1 },
        });
    }
    Some(Summary {
        mean: m,
        spread: sd,
        interval: Some((m - sd, m + sd)),
        text: format!("{m:.2} ± {sd:.2}"),
        seeds: c.len(),
    })
}

/// What [`summary`] gives.
struct Summary {
    mean: f64,
    spread: f64,
    /// The error bar a figure draws.
    interval: Option<(f64, f64)>,
    text: String,
    seeds: usize,
}

fn label_of(id: &str) -> &'static str {
    super::rows::known_rows().find(|r| r.id == id).map_or("?", |r| r.label)
}

/// The report's Markdown; `levels` are the SIMD levels of the run's detector jobs ([`simd_levels`]).
pub fn markdown(
    plan: &Plan,
    recs: &[Record],
    figures: &[(String, PathBuf)],
    levels: &BTreeMap<String, Vec<String>>,
) -> String {
    let mut md = String::new();
    let p = &plan.profile;
    let _ = writeln!(md, "# vfield bench kitti: {} profile\n", p.name);
    // The seeds whose evaluations are done (not just a training loss or an ASR): a run still going (or a shard's
    // folder) reports what it has.
    let evaluated: std::collections::BTreeSet<u64> = recs
        .iter()
        .filter(|r| r.domain == "kitti" && !["train_loss", "asr", MINUS_STANDARD].contains(&r.metric.as_str()))
        .map(|r| r.seed)
        .collect();
    let seeds = if evaluated.len() as u64 == plan.seeds {
        seed_count(plan.seeds)
    } else {
        format!(
            "**{} of the run's {} seeds evaluated so far** (seeds {:?}; a cell is over the seeds it has)",
            evaluated.len(),
            plan.seeds,
            evaluated
        )
    };
    let _ = writeln!(
        md,
        "{seeds}; detector network `{}`, {} epochs per row; fields G = 12 x N = {}, {} learning epochs; {} bootstrap \
         resamples per interval. Car 3D AP R40 (R11 in metrics.json), percent.\n",
        p.network, p.epochs, p.variants, p.learn_epochs, p.bootstrap
    );
    let source = |given: &Option<PathBuf>, sim: String| given.as_ref().map_or(sim, |g| format!("`{}`", g.display()));
    let seed = |k: &str| super::plan::SIM_SEEDS.iter().find(|(n, _)| *n == k).map_or(0, |(_, s)| *s);
    // The SIMD levels go before the sources: a reader must know first whether the rows are comparable.
    let _ = writeln!(md, "{}\n", simd_note(levels));
    let _ = writeln!(md, "**Sources of the columns:**\n");
    let sets = [
        (
            &plan.sources.kitti,
            "KITTI columns (easy / mod. / hard, ASR)",
            "KITTI-like",
            "kitti",
            p.kitti_frames,
            "val split; IoU 0.7, the devkit's difficulties",
        ),
        (
            &plan.sources.waymo,
            "Waymo",
            "Waymo-like",
            "waymo",
            p.waymo_frames,
            "the transfer transform: crop x in [0, 70] m, |y| <= 40 m, lowered 1.6 m; IoU 0.5, `visible`",
        ),
        (
            &plan.sources.crashd,
            "CrashD",
            "CrashD-like",
            "crashd",
            p.crashd_scenes,
            "IoU 0.7, `visible`: docs/EVALUATION.md's out-of-domain protocol",
        ),
    ];
    for (given, column, like, kind, frames, rule) in sets {
        let version = super::data::renderer_version(kind);
        let sim =
            format!("{like}, `vfield sim {kind} --frames {frames} --seed {}`, renderer version {version}", seed(kind));
        let _ = writeln!(md, "- {column}: {} ({rule})", source(given, sim));
    }
    md.push('\n');
    // A run of several seeds with one evaluated so far has no spread yet: it reads like a one-seed run.
    let spread_note = if evaluated.len() > 1 {
        format!(
            "mean ± std over {}; **bold**: differs from the standard row by more than twice the larger of the \
             two stds; a cell over one seed shows its 95 % bootstrap interval over frames and is not compared. \
             †: the 95 % interval over frames of the row's difference to the standard row (paired, averaged over \
             the seeds; the next table) excludes 0. A difference is more than noise only when it is both: bold \
             says the training seeds did not make it, † that the draw of the test frames did not. Both are per \
             cell: of twenty cells without a difference, about one carries a † by chance",
            seed_count(evaluated.len() as u64)
        )
    } else {
        let more = if plan.seeds > 1 {
            "not compared with other rows until a second seed is evaluated"
        } else {
            "differences between rows need `--seeds K`, K >= 2, to be called"
        };
        format!(
            "one seed: the value with its 95 % bootstrap interval over frames ({more}); \
             †: the 95 % interval over frames of the row's paired difference to the standard row excludes 0"
        )
    };
    let _ = writeln!(md, "## Table 1 (PointPillars block), ours\n\n{spread_note}.\n");
    let header = |md: &mut String| table_head(md, COLUMNS.iter().map(|c| c.0));
    header(&mut md);
    // The standard row's cells, which every other row is compared with.
    let bases: Vec<_> = COLUMNS.iter().map(|c| summary(&cell(recs, "standard", c))).collect();
    for r in &plan.rows {
        let _ = write!(md, "| {} |", r.label);
        for (c, base) in COLUMNS.iter().zip(&bases) {
            let here = summary(&cell(recs, r.id, c));
            let text = match (&here, base) {
                // The rule compares seed-to-seed spreads: a cell over one seed (its spread is a bootstrap
                // interval over frames, not over seeds) is shown but never called different.
                (Some(h), Some(b)) if plan.seeds > 1 && r.id != "standard" && h.seeds > 1 && b.seeds > 1 => {
                    let spread = h.spread.max(b.spread);
                    if (h.mean - b.mean).abs() > 2.0 * spread && spread > 0.0 {
                        format!("**{}**", h.text)
                    } else {
                        h.text.clone()
                    }
                }
                (Some(h), _) => h.text.clone(),
                (None, _) => "-".to_string(),
            };
            let dagger = match paired(recs, r.id, c) {
                Some(Record { ci: Some([lo, hi]), .. }) if *lo > 0.0 || *hi < 0.0 => " †",
                _ => "",
            };
            let _ = write!(md, " {text}{dagger} |");
        }
        md.push('\n');
    }
    let _ = writeln!(
        md,
        "\nASR: the share of the standard detector's val cars found on clean input (3D IoU > 0.7, score > 0.1) that \
         it misses after the row's attack: the baselines learned on the val split itself (sample-specific, as the \
         paper's `*`), the fields on the train split.\n"
    );
    // The rows and columns of the two tables of differences to the standard row.
    let others: Vec<&Row> = plan.rows.iter().filter(|r| r.id != "standard").collect();
    let diff_cols: Vec<&Column> = COLUMNS.iter().filter(|c| c.3 != "asr").collect();
    if recs.iter().any(|x| x.metric == MINUS_STANDARD) {
        let _ = writeln!(
            md,
            "## Differences to the standard row, paired over frames\n\nEach row's AP minus the standard row's of the \
             same seed, averaged over the seeds, and its 95 % interval over {} resamples of each test set's frames \
             (every detector's predictions resampled with the same draws). The interval is the test set's sampling \
             of the difference; it leaves out the seeds' spread, which Table 1's bold rule measures. **Bold**: the \
             interval excludes 0.\n",
            p.bootstrap
        );
        difference_table(&mut md, &others, &diff_cols, |r, c| match paired(recs, r.id, c) {
            Some(Record { ap_r40, ci: Some([lo, hi]), .. }) => {
                Some((format!("{ap_r40:+.2} [{lo:+.1}, {hi:+.1}]"), *lo > 0.0 || *hi < 0.0))
            }
            _ => None,
        });
    }
    // The same differences paired by seed: the spread the frames' interval leaves out, without Table 1's rule's
    // assumption that the two rows' seeds are unrelated (a field row is learned against its seed's standard
    // detector).
    let by_seed = |r: &Row, c: &Column| over_seeds_cell(&seed_differences(recs, r.id, c));
    if others.iter().any(|r| diff_cols.iter().any(|c| by_seed(r, c).is_some())) {
        let _ = writeln!(
            md,
            "## Differences to the standard row, paired over seeds\n\nAt each seed, the row's AP minus the standard \
             row's of the same seed (the seed's fields and attacks are learned against that standard detector); the \
             mean over the seeds, its 95 % interval over seeds (Student's t with K - 1 degrees of freedom: mean ± \
             t * std / sqrt(K)), and (k/K) the seeds at which the row is ahead. The interval is the training seeds' \
             sampling of the difference, which the frames' interval leaves out; pairing by seed removes what the \
             two rows of one seed share, which Table 1's rule counts as spread. **Bold**: the interval excludes 0. \
             With few seeds it is wide (t = {:.2} for 3 seeds, {:.2} for 5).\n",
            t975(2),
            t975(4)
        );
        difference_table(&mut md, &others, &diff_cols, by_seed);
    }
    let _ = writeln!(md, "## Table 1 (PointPillars block), the paper's: real KITTI, Waymo and CrashD\n");
    header(&mut md);
    for r in &plan.rows {
        let _ = write!(md, "| {} |", r.label);
        for v in r.paper {
            let _ = write!(md, " {} |", v.map_or("-".to_string(), |x| format!("{x:.2}")));
        }
        md.push('\n');
    }
    md.push_str("\nThe no-learn row's figures are Table 5's \"no learn\" (it reports mod., ASR, Waymo, normal clean and rare crash).\n\n");

    // The domain gap of the standard detector.
    let _ = writeln!(md, "## The domain gap of the standard detector\n");
    md.push_str("| set | Car 3D AP R40 | vs KITTI mod. |\n|---|---:|---:|\n");
    let base = &bases[1];
    for (i, c) in COLUMNS.iter().enumerate().filter(|(i, _)| [1usize, 4, 5, 6, 7, 8].contains(i)) {
        if let Some(h) = &bases[i] {
            let gap = match (base, i) {
                (_, 1) => "-".to_string(),
                (Some(b), _) => format!("{:+.2}", h.mean - b.mean),
                (None, _) => "-".to_string(),
            };
            let _ = writeln!(md, "| {} | {} | {gap} |", if i == 1 { "KITTI mod." } else { c.0 }, h.text);
        }
    }
    md.push('\n');

    // Table 5.
    let _ = writeln!(md, "## Table 5: ASR of the field variants against the standard detector\n");
    md.push_str("| variant | ours | the paper's |\n|---|---:|---:|\n");
    for (v, paper) in TABLE5.iter().zip([10.1, 97.7, 59.5, 63.4]) {
        let vals: Vec<f64> = recs.iter().filter(|r| r.row == format!("table5:{v}")).map(|r| r.ap_r40).collect();
        let ours = match vals.len() {
            0 => "-".to_string(),
            1 => format!("{:.1}", vals[0]),
            _ => {
                let (m, sd) = mean_std(&vals);
                format!("{m:.1} ± {sd:.1}")
            }
        };
        let _ = writeln!(md, "| {v} | {ours} | {paper:.1} |");
    }
    md.push('\n');

    // CrashD breakdown.
    let _ = writeln!(
        md,
        "## CrashD breakdown (supp. Table 11): Car 3D AP R40, `visible`, and TP / FP / FN at IoU 0.7 (seed 0)\n"
    );
    let mut groups: Vec<&str> =
        recs.iter().filter(|r| r.domain == "crashd" && r.seed == 0).map(|r| r.group.as_str()).collect();
    groups.sort_unstable();
    groups.dedup();
    let shown: Vec<&Row> = plan.rows.iter().filter(|r| ["standard", "vfield", "no-learn"].contains(&r.id)).collect();
    md.push_str("| group |");
    for r in &shown {
        let _ = write!(md, " {} AP | TP / FP / FN |", r.label);
    }
    md.push_str("\n|---|");
    md.push_str(&"---:|---:|".repeat(shown.len()));
    md.push('\n');
    for g in &groups {
        let _ = write!(md, "| {g} |");
        for r in &shown {
            let rec = recs.iter().find(|x| {
                x.row == r.id
                    && x.seed == 0
                    && x.domain == "crashd"
                    && x.group == *g
                    && x.metric == "3d"
                    && x.difficulty == "visible"
            });
            match rec {
                Some(x) => {
                    let c = x.counts.map_or("-".to_string(), |[tp, fp, fn_]| format!("{tp} / {fp} / {fn_}"));
                    let _ = write!(md, " {:.2} | {c} |", x.ap_r40);
                }
                None => md.push_str(" - | - |"),
            }
        }
        md.push('\n');
    }
    md.push_str("\nEvery row, seed and group is in metrics.json.\n\n");
    if !figures.is_empty() {
        md.push_str("## Figures\n\n");
        for (caption, path) in figures {
            let _ = writeln!(md, "**{caption}**\n\n![{caption}]({})\n", path.display());
        }
    }
    md
}

/// A table of differences to the standard row: one line per row, one cell per column from `cell` (its text and
/// whether it is called, in bold), `-` where it has none.
fn difference_table(
    md: &mut String,
    rows: &[&Row],
    cols: &[&Column],
    cell: impl Fn(&Row, &Column) -> Option<(String, bool)>,
) {
    table_head(md, cols.iter().map(|c| c.0));
    for r in rows {
        let _ = write!(md, "| {} |", r.label);
        for c in cols {
            let text = match cell(r, c) {
                Some((t, true)) => format!("**{t}**"),
                Some((t, false)) => t,
                None => "-".to_string(),
            };
            let _ = write!(md, " {text} |");
        }
        md.push('\n');
    }
    md.push('\n');
}

/// A Markdown table's head: a `method` column, then one right-aligned column per label.
fn table_head<'a>(md: &mut String, labels: impl Iterator<Item = &'a str>) {
    md.push_str("| method |");
    let mut n = 0;
    for l in labels {
        let _ = write!(md, " {l} |");
        n += 1;
    }
    md.push_str("\n|---|");
    md.push_str(&"---:|".repeat(n));
    md.push('\n');
}

/// "1 seed", "3 seeds".
fn seed_count(n: u64) -> String {
    if n == 1 { "1 seed".to_string() } else { format!("{n} seeds") }
}

/// The out-of-domain AP per row with error bars (std over seeds, or the bootstrap interval for one seed).
fn ood_figure(plan: &Plan, recs: &[Record], path: &Path) -> Result<()> {
    let cols: Vec<_> = COLUMNS.iter().filter(|c| c.3 != "asr").collect();
    let groups: Vec<String> =
        cols.iter().map(|c| if c.1 == "kitti" { format!("KITTI {}", c.0) } else { c.0.to_string() }).collect();
    let series: Vec<String> = plan.rows.iter().map(|r| r.label.to_string()).collect();
    let bars: Vec<Vec<Option<vfield_viz::Bar>>> = plan
        .rows
        .iter()
        .map(|r| {
            cols.iter()
                .map(|c| summary(&cell(recs, r.id, c)).map(|h| vfield_viz::Bar { value: h.mean, error: h.interval }))
                .collect()
        })
        .collect();
    let title = format!("Car 3D AP R40 per row and set ({} profile, {})", plan.profile.name, seed_count(plan.seeds));
    let img = vfield_viz::bar_figure(&title, "AP R40 (%)", &groups, &series, &bars, 1280, 520)?;
    img.save_png(path)?;
    Ok(())
}

/// The report's paragraph on the SIMD levels of its detector jobs: one level named; several called out with their
/// jobs, since burn-flex computes other bytes at each (docs/ARCHITECTURE.md, "Determinism").
fn simd_note(levels: &BTreeMap<String, Vec<String>>) -> String {
    const WHY: &str = "burn-flex's kernels compute other bytes at each level, so the same seed trains another \
                       detector there, as another seed would (docs/ARCHITECTURE.md, \"Determinism\")";
    match levels.len() {
        0 => "No detector job is done yet.".to_string(),
        1 => {
            let (level, jobs) = levels.iter().next().map_or(("", 0), |(l, j)| (l.as_str(), j.len()));
            if level == "not recorded" {
                format!(
                    "The SIMD level of the {jobs} detector jobs is not recorded (their done markers are older than \
                     the record); rows are comparable only if they ran on CPUs of one level: {WHY}."
                )
            } else {
                format!(
                    "All {jobs} detector jobs (training, fields, attacks, predictions) ran at SIMD level `{level}` \
                     (burn-flex's kernels on that CPU); on a CPU of another level {WHY}."
                )
            }
        }
        _ => {
            let list: Vec<String> = levels
                .iter()
                .map(|(level, jobs)| {
                    let shown: Vec<&str> = jobs.iter().take(4).map(String::as_str).collect();
                    let more = if jobs.len() > 4 { format!(" and {} more", jobs.len() - 4) } else { String::new() };
                    format!("`{level}`: {} job(s), {}{more}", jobs.len(), shown.join(", "))
                })
                .collect();
            format!(
                "**The detector jobs ran at {} SIMD levels** ({}). {WHY}: compare only rows whose jobs share a level, \
                 or rerun the others on such a CPU.",
                levels.len(),
                list.join("; ")
            )
        }
    }
}

/// Writes metrics.json, report.md and figures/ into `root`; returns the report's path.
///
/// # Errors
/// A job's output that does not parse, a file that cannot be written.
pub fn write(root: &Path, plan: &Plan) -> Result<PathBuf> {
    let recs = collect(root, plan)?;
    crashd_io::write_atomic(&root.join("metrics.json"), serde_json::to_string_pretty(&recs)?.as_bytes())?;
    let fig_dir = root.join("figures");
    std::fs::create_dir_all(&fig_dir).with_context(|| format!("creating {}", fig_dir.display()))?;
    let mut figures = Vec::new();
    if !recs.is_empty() {
        ood_figure(plan, &recs, &fig_dir.join("ap_per_row.png"))?;
        figures.push(("Car 3D AP R40 per row and set".to_string(), PathBuf::from("figures/ap_per_row.png")));
    }
    let copy = |from: PathBuf, to: &str, caption: &str, figures: &mut Vec<(String, PathBuf)>| -> Result<()> {
        if from.is_file() {
            let bytes = std::fs::read(&from).with_context(|| format!("reading {}", from.display()))?;
            crashd_io::write_atomic(&fig_dir.join(to), &bytes)?;
            figures.push((caption.to_string(), Path::new("figures").join(to)));
        }
        Ok(())
    };
    copy(
        root.join(job_dir("figure-field-s0")).join("field.png"),
        "field.png",
        "A car of the KITTI val split under a learned field (seed 0), coloured by displacement along the ray",
        &mut figures,
    )?;
    for r in ["standard", "vfield"] {
        copy(
            root.join(job_dir(&format!("eval-{r}-s0"))).join("pr/car_3d_pr.png"),
            &format!("pr_{r}.png"),
            &format!("PR curves, Car 3D, KITTI val: {} (seed 0)", label_of(r)),
            &mut figures,
        )?;
    }
    let md = markdown(plan, &recs, &figures, &simd_levels(root));
    let path = root.join("report.md");
    crashd_io::write_atomic(&path, md.as_bytes())?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::super::plan::{Profile, Sources};
    use super::super::rows::row;
    use super::*;

    fn moderate(seed: u64, ap: f64) -> Record {
        Record {
            row: "standard".into(),
            seed,
            domain: "kitti".into(),
            group: String::new(),
            class: "Car".into(),
            metric: "3d".into(),
            iou: 0.7,
            difficulty: "moderate".into(),
            ap_r40: ap,
            ap_r11: None,
            num_gt: None,
            ci: None,
            counts: None,
            over_seeds: None,
        }
    }

    #[test]
    fn the_report_says_which_simd_levels_its_detector_jobs_ran_at() {
        let tmp = tempfile::tempdir().unwrap();
        let mark = |job: &str, simd: Option<&str>| {
            let dir = tmp.path().join(job_dir(job));
            std::fs::create_dir_all(&dir).unwrap();
            let mut v = serde_json::json!({ "job": job, "fingerprint": "f", "deps": [] });
            if let Some(l) = simd {
                v["simd"] = l.into();
            }
            std::fs::write(dir.join("done.json"), v.to_string()).unwrap();
        };
        assert_eq!(simd_note(&simd_levels(tmp.path())), "No detector job is done yet.");
        mark("data-kitti", Some("x86_64 V3"));
        mark("train-standard-s0", Some("x86_64 V4"));
        mark("eval-standard-s0", Some("x86_64 V4"));
        std::fs::create_dir_all(tmp.path().join(job_dir("train-vfield-s0"))).unwrap();
        let levels = simd_levels(tmp.path());
        // The data job does not run the detector; a job without a done marker is not counted.
        assert_eq!(levels.len(), 1, "{levels:?}");
        let note = simd_note(&levels);
        assert!(note.starts_with("All 2 detector jobs") && note.contains("`x86_64 V4`"), "{note}");
        mark("train-vfield-s0", Some("x86_64 V3"));
        mark("asr-l2-s0", None);
        let note = simd_note(&simd_levels(tmp.path()));
        assert!(note.starts_with("**The detector jobs ran at 3 SIMD levels**"), "{note}");
        assert!(note.contains("`x86_64 V3`: 1 job(s), train-vfield-s0"), "{note}");
        assert!(note.contains("`x86_64 V4`: 2 job(s), eval-standard-s0, train-standard-s0"), "{note}");
        assert!(note.contains("`not recorded`: 1 job(s), asr-l2-s0"), "{note}");
    }

    #[test]
    fn the_seeds_paired_table_calls_a_difference_the_seeds_agree_on() {
        assert_eq!(t975(2), 4.303);
        assert_eq!(t975(4), 2.776);
        assert!((t975(60) - 2.000).abs() < 2e-3 && t975(0).is_infinite());
        // Seeds where the row is a point ahead each time, on standard detectors far apart: Table 1's rule (twice
        // the larger std) does not call it, the seeds' pairing does.
        let d = over_seeds_cell(&[1.1, 0.9, 1.0]).unwrap();
        assert_eq!(d, ("+1.00 [+0.8, +1.2] (3/3)".to_string(), true));
        let (text, called) = over_seeds_cell(&[2.0, 3.0, -2.5]).unwrap();
        assert!(!called && text.ends_with("(2/3)"), "{text}");
        assert!(over_seeds_cell(&[1.0]).is_none());
        let plan = Plan {
            profile: Profile::named("smoke").unwrap(),
            seeds: 3,
            row_ids: vec!["standard".into(), "vfield".into()],
            sources: Sources::default(),
            rows: vec![row("standard").unwrap(), row("vfield").unwrap()],
        };
        let other = |seed: u64, ap: f64| Record { row: "vfield".into(), ..moderate(seed, ap) };
        // Seed 3 of the row has no standard detector to pair with: left out.
        let recs = [
            moderate(0, 60.0),
            moderate(1, 64.0),
            moderate(2, 68.0),
            other(0, 61.1),
            other(1, 64.9),
            other(2, 69.0),
            other(3, 10.0),
        ];
        let md = markdown(&plan, &recs, &[], &BTreeMap::new());
        assert!(md.contains("## Differences to the standard row, paired over seeds"), "{md}");
        assert!(md.contains("| - | **+1.00 [+0.8, +1.2] (3/3)** | - |"), "{md}");
        assert_eq!(seed_differences(&recs, "vfield", &COLUMNS[1]).len(), 3);
        let md = markdown(&plan, &recs[..6], &[], &BTreeMap::new());
        assert!(md.contains("| 3D-VField | - | 65.00 ± 3.95 | - |"), "Table 1's rule does not call it: {md}");
        assert!(md.contains("| - | **+1.00 [+0.8, +1.2] (3/3)** | - |"), "{md}");
    }

    #[test]
    fn a_run_still_going_reports_the_seeds_it_has() {
        let plan = Plan {
            profile: Profile::named("smoke").unwrap(),
            seeds: 3,
            row_ids: vec!["standard".into()],
            sources: Sources::default(),
            rows: vec![row("standard").unwrap()],
        };
        // Seed 2 has trained (its loss is a record) but is not evaluated yet.
        let loss = Record { metric: "train_loss".into(), iou: 0.0, difficulty: String::new(), ..moderate(2, 0.7) };
        let two = [moderate(0, 60.0), moderate(1, 62.0), loss];
        let md = markdown(&plan, &two, &[], &BTreeMap::new());
        assert!(md.contains("2 of the run's 3 seeds evaluated so far** (seeds {0, 1}"), "{md}");
        assert!(md.contains("mean ± std over 2 seeds") && md.contains("61.00 ± 1.41"), "{md}");
        // A row with one seed among rows with three is shown with its interval and never bolded: the rule is
        // about the seeds' spread.
        let mut plan2 = plan.clone();
        plan2.row_ids.push("vfield".into());
        plan2.rows.push(row("vfield").unwrap());
        let one = Record { row: "vfield".into(), ci: Some([30.0, 34.0]), ..moderate(0, 32.0) };
        let mixed = [moderate(0, 60.0), moderate(1, 62.0), moderate(2, 61.0), one];
        let md = markdown(&plan2, &mixed, &[], &BTreeMap::new());
        assert!(md.contains("| 32.00 [30.0, 34.0] |") && !md.contains("**32.00"), "{md}");
        let other = |seed: u64, ap: f64| Record { row: "vfield".into(), ..moderate(seed, ap) };
        let called = [moderate(0, 60.0), moderate(1, 62.0), moderate(2, 61.0), other(0, 32.0), other(1, 33.0)];
        assert!(markdown(&plan2, &called, &[], &BTreeMap::new()).contains("**32.50 ± 0.71**"));
        // The paired difference over frames: a dagger in Table 1 and its own table, bold where it excludes 0.
        let diff = |ap: f64, lo: f64, hi: f64| Record {
            row: "vfield".into(),
            metric: MINUS_STANDARD.into(),
            ci: Some([lo, hi]),
            over_seeds: Some(2),
            ..moderate(0, ap)
        };
        let with = |d: Record| {
            let mut v = called.to_vec();
            v.push(d);
            markdown(&plan2, &v, &[], &BTreeMap::new())
        };
        let md = with(diff(-28.5, -31.0, -26.0));
        assert!(md.contains("**32.50 ± 0.71** †") && md.contains("| **-28.50 [-31.0, -26.0]** |"), "{md}");
        assert!(md.contains("## Differences to the standard row, paired over frames"), "{md}");
        let md = with(diff(-0.5, -1.5, 0.5));
        assert!(md.contains("**32.50 ± 0.71** |") && md.contains("| -0.50 [-1.5, +0.5] |"), "{md}");
        assert!(
            !markdown(&plan2, &called, &[], &BTreeMap::new()).contains("paired over frames"),
            "no paired job, no table"
        );
        let three = [moderate(0, 60.0), moderate(1, 62.0), moderate(2, 61.0)];
        assert!(
            !markdown(&plan2, &mixed, &[], &BTreeMap::new()).contains("paired over seeds"),
            "one seed of the row: no table"
        );
        let md = markdown(&plan, &three, &[], &BTreeMap::new());
        assert!(md.contains("3 seeds;") && !md.contains("so far") && md.contains("mean ± std over 3 seeds"), "{md}");
        // One seed of three evaluated: no spread yet, so no "mean ± std over 1 seeds".
        let md = markdown(&plan, &[moderate(0, 60.0)], &[], &BTreeMap::new());
        assert!(md.contains("1 of the run's 3 seeds evaluated so far** (seeds {0}"), "{md}");
        assert!(!md.contains("mean ± std") && md.contains("until a second seed is evaluated"), "{md}");
    }
}
