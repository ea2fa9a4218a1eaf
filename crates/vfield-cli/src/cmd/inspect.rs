//! `vfield inspect PATH... [--json]`: detects the dataset layout, loads every frame and prints what it holds and
//! every problem found; exits non-zero when a file failed to parse. Several paths are the roots of one CrashD set
//! (its two downloads). The work is `crashd_io::inspect`; a `vfield sim` set that is unfinished or was changed
//! after it finished is among the warnings (`crashd_io::manifest`).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use crashd_io::inspect::{InspectReport, inspect};
use crashd_io::layout::open_roots;

/// Frames above which a progress bar is drawn (text mode only).
const PROGRESS_MIN_FRAMES: usize = 200;

/// Arguments of `vfield inspect`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Dataset folder: a KITTI root (or its `training/`), a CrashD root or class folder, a Waymo KITTI-format root;
    /// several CrashD roots (the undamaged and the damaged download) are read as one set.
    #[arg(required = true)]
    pub paths: Vec<PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Runs the subcommand.
///
/// # Errors
/// When the folder matches no layout, or when any file failed to parse (after printing the report).
pub fn run(args: &Args) -> Result<()> {
    let shown: Vec<String> = args.paths.iter().map(|p| p.display().to_string()).collect();
    let opened = open_roots(&args.paths).with_context(|| format!("cannot open {}", shown.join(", ")))?;
    let n = opened.source.len();
    let bar = (!args.json && n >= PROGRESS_MIN_FRAMES).then(|| {
        let pb = indicatif::ProgressBar::new(n as u64);
        if let Ok(style) = indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} frames {elapsed} eta {eta}") {
            pb.set_style(style);
        }
        pb
    });
    let tick = || {
        if let Some(pb) = &bar {
            pb.inc(1);
        }
    };
    let report = inspect(opened, &tick);
    if let Some(pb) = &bar {
        pb.finish_and_clear();
    }
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", text(&report, &shown.join(", ")));
        for p in &args.paths {
            if let Some(line) = manifest_line(p) {
                println!("{line}");
            }
        }
    }
    if !report.problems.is_empty() {
        let files: Vec<&str> = report.problems.iter().map(|p| p.file.as_str()).collect();
        bail!("{} file(s) failed to parse: {}", files.len(), files.join(", "));
    }
    Ok(())
}

/// What the dataset's manifest says, in one line (its problems are among the report's warnings).
fn manifest_line(path: &std::path::Path) -> Option<String> {
    let file = crashd_io::manifest::find_manifest(path)?;
    let m = crashd_io::manifest::Manifest::read(&file).ok()?;
    let state = if m.finished { "finished" } else { "UNFINISHED" };
    Some(format!(
        "manifest: {} ({} {}, `{}`, {} frames, {state})",
        file.display(),
        m.tool,
        m.version,
        m.command,
        m.frames
    ))
}

fn text(r: &InspectReport, path: &str) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(s, "layout: {} ({path})", r.layout.name());
    let _ = writeln!(s, "frames: {} loaded, {} file(s) failed", r.frames.len(), r.problems.len());
    if let Some((lo, med, hi)) = r.points_stats() {
        let _ = writeln!(s, "points per frame: min {lo} / median {med} / max {hi}");
    }
    let per_class = r.objects_per_class();
    let classes: Vec<String> = per_class.iter().map(|(k, n)| format!("{k} {n}")).collect();
    let _ =
        writeln!(s, "objects per class: {}", if classes.is_empty() { "none".to_string() } else { classes.join(", ") });
    if let Some(t) = &r.crashd_totals {
        let _ = writeln!(s, "{}", t.summary());
    }
    if !r.categories.is_empty() {
        let _ = writeln!(s, "crashd categories:");
        let _ = writeln!(s, "  {:<28} {:<14} {:>7} {:>6} {:>9}", "folder", "group", "frames", "cars", "with twin");
        for c in &r.categories {
            let _ = writeln!(s, "  {:<28} {:<14} {:>7} {:>6} {:>9}", c.folder, c.group, c.frames, c.cars, c.with_twin);
        }
    }
    let _ = writeln!(s, "frames:");
    for f in &r.frames {
        let objs: Vec<String> = f.objects.iter().map(|(k, n)| format!("{k}:{n}")).collect();
        let name = f.folder.as_ref().map_or_else(|| f.id.clone(), |d| format!("{d}/{}", f.id));
        let twin = f.twin.as_ref().map(|t| format!("  twin {t}")).unwrap_or_default();
        let _ = writeln!(s, "  {name:<20} points {:>7}  objects {}{twin}", f.points, objs.join(" "));
    }
    if !r.warnings.is_empty() {
        let _ = writeln!(s, "warnings ({}):", r.warnings.len());
        for w in &r.warnings {
            let _ = writeln!(s, "  {}: {}", w.frame, w.warning);
        }
    }
    if !r.problems.is_empty() {
        let _ = writeln!(s, "problems ({}):", r.problems.len());
        for p in &r.problems {
            let _ = writeln!(s, "  {}", p.error);
        }
    }
    s
}
