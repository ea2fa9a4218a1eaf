//! `vfield attack`: attacks every object of a split's frames and writes the detector's predictions on the
//! attacked frames (with a manifest of what was done to which object), so that `vfield eval --pred CLEAN
//! --asr-pred OUT` gives the ASR; the ASR against the clean predictions is printed too, and `OUT/attack.json`
//! holds it with the time per attacked object. `--method vfield` (the default) deforms with a bank's fields; the
//! sample-specific baselines of Table 1 (`l2`, `chamfer`, `generation`, `removal`) are learned on the attacked
//! split itself, as the paper did, and cached (`--cache`) so that a rerun reuses them.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use vfield_bank::FieldBank;
use vfield_core::adversarial::{CacheSpec, prepare};
use vfield_core::attack::{VariantChoice, asr_between, attack_with_bank};
use vfield_core::baselines::{Budget, Method};
use vfield_detect::run::evaluate::predict_frames;
use vfield_detect::run::predict::write_predictions;
use vfield_detect::run::train::{load_run, run_weights};
use vfield_detect::{LabelledFrame, Sample};

/// Arguments of `vfield attack`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The detector's run directory.
    #[arg(long)]
    pub run: PathBuf,
    /// The attack: `vfield` (a bank's fields), `l2`, `chamfer`, `generation`, `removal`.
    #[arg(long, default_value = "vfield")]
    pub method: String,
    /// The field bank (`--method vfield`).
    #[arg(long)]
    pub bank: Option<PathBuf>,
    /// Dataset directory.
    #[arg(long)]
    pub data: PathBuf,
    /// The split to attack (`ImageSets/<split>.txt`; empty: every frame).
    #[arg(long, default_value = "val")]
    pub split: String,
    /// Attack only the first N frames of the split (0: all).
    #[arg(long, default_value_t = 0)]
    pub frames: usize,
    /// Output directory for the attacked frames' prediction files.
    #[arg(long)]
    pub out: PathBuf,
    /// `vfield`: draw each object's variant from this seed; baselines: the seed of the initial displacements.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Use this variant for every object instead of drawing one.
    #[arg(long, conflicts_with = "all_variants")]
    pub variant: Option<usize>,
    /// Attack with every variant in turn: `OUT/variant_NN/` each.
    #[arg(long)]
    pub all_variants: bool,
    /// Baselines: the class attacked.
    #[arg(long, default_value = "Car")]
    pub class: String,
    /// Baselines: optimisation steps per batch (the budget's default when absent).
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Baselines: where the adversarial examples are cached (default `OUT/examples`).
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// Backend: `flex` (CPU, default) or `wgpu`.
    #[arg(long, default_value = "flex")]
    pub device: String,
}

pub fn run(a: &Args) -> Result<()> {
    let base = super::train::device(&a.device)?;
    let baseline = if a.method == "vfield" { None } else { Some(Method::from_name(&a.method)?) };
    // The baselines take gradients through the detector.
    let device = if baseline.is_some() { base.autodiff() } else { base };
    let (cfg, detector) =
        load_run(&a.run, &device).with_context(|| format!("loading the detector {}", a.run.display()))?;
    let classes = cfg.model.class_names();
    let spec = super::train::Frames {
        split: &a.split,
        fov_filter: cfg.data.fov_filter,
        classes: &classes,
        limit: a.frames,
        require_annotations: true,
    };
    let frames = super::train::load_split(&a.data, &spec)?.frames;
    let bs = cfg.train.batch_size;
    let clean = predict_frames(&detector, &frames, bs)?;
    let origin = nalgebra::Point3::origin();
    let Some(method) = baseline else {
        let Some(bank_path) = &a.bank else { bail!("--method vfield needs --bank") };
        let bank = FieldBank::load(bank_path)?;
        let Some(class) = classes.iter().position(|c| c.eq_ignore_ascii_case(&bank.meta().class)) else {
            bail!(
                "the bank deforms `{}`, which the detector {} does not detect ({classes:?})",
                bank.meta().class,
                a.run.display()
            );
        };
        let choices: Vec<(VariantChoice, PathBuf)> = if a.all_variants {
            (0..bank.variants()).map(|v| (VariantChoice::Fixed(v), a.out.join(format!("variant_{v:02}")))).collect()
        } else if let Some(v) = a.variant {
            vec![(VariantChoice::Fixed(v), a.out.clone())]
        } else {
            vec![(VariantChoice::Seeded(a.seed), a.out.clone())]
        };
        for (choice, out) in choices {
            let start = Instant::now();
            let (deformed, applied) = attack_with_bank(&bank, &frames, class, choice, &origin)?;
            let seconds = start.elapsed().as_secs_f64();
            let dets = predict_frames(&detector, &deformed, bs)?;
            write_predictions(&out, &deformed, &dets, &classes)?;
            let manifest: Vec<serde_json::Value> = frames
                .iter()
                .zip(&applied)
                .map(|(f, ap)| {
                    serde_json::json!({
                        "frame": f.sample.id,
                        "objects": ap.iter().map(|(o, g, v)| serde_json::json!({"object": o, "group": g, "variant": v})).collect::<Vec<_>>(),
                    })
                })
                .collect();
            let text = serde_json::to_string_pretty(&serde_json::json!({ "bank": bank_path, "frames": manifest }))?;
            crashd_io::write_atomic(&out.join("manifest.json"), text.as_bytes())?;
            let asr = asr_between(&detector, &frames, &clean, &dets, &bank.meta().class)?;
            let objects = applied.iter().map(Vec::len).sum();
            summary(
                &out,
                "vfield",
                &serde_json::json!({ "bank": bank_path }),
                objects,
                (objects > 0).then_some((objects, seconds)),
                &asr,
            )?;
        }
        return Ok(());
    };
    if a.bank.is_some() {
        bail!("--bank is for --method vfield; `{}` learns its examples on the split itself", a.method);
    }
    let Some(class) = classes.iter().position(|c| c.eq_ignore_ascii_case(&a.class)) else {
        bail!("the detector {} does not detect `{}` ({classes:?})", a.run.display(), a.class);
    };
    let (weights, _) = run_weights(&a.run)?;
    let mut budget = Budget { seed: a.seed, batch_size: bs, ..Budget::default() };
    if let Some(n) = a.iterations {
        budget.iterations = n;
    }
    let cache_spec = CacheSpec {
        method,
        budget,
        class: classes[class].clone(),
        detector_sha256: vfield_core::learn::file_sha256(&weights)?,
    };
    let root = a.cache.clone().unwrap_or_else(|| a.out.join("examples"));
    let samples: Vec<&Sample> = frames.iter().map(|f| &f.sample).collect();
    let (report, cached) = prepare(&detector, &samples, class, &cache_spec, &root, &mut |done, total| {
        eprintln!("{}: {done} / {total} frames attacked", method.name());
    })
    .with_context(|| format!("attacking {} with {}", a.data.display(), method.name()))?;
    eprintln!(
        "{}: {} frames attacked now ({} batches from a kept L2 stage), {} reused from {}",
        method.name(),
        report.computed,
        report.stages_reused,
        report.reused,
        report.folder.display()
    );
    let Some(examples) = samples.iter().map(|s| cached.frame(&s.id)).collect::<Option<Vec<_>>>() else {
        bail!("the prepared examples lack a frame of {} (two frames with one id?)", a.data.display());
    };
    let attacked: Vec<LabelledFrame> = frames
        .iter()
        .zip(&examples)
        .map(|(f, e)| {
            let mut g = f.clone();
            g.sample.points = e.apply_all(&f.sample.points);
            g
        })
        .collect();
    let dets = predict_frames(&detector, &attacked, bs)?;
    write_predictions(&a.out, &attacked, &dets, &classes)?;
    let manifest: Vec<serde_json::Value> = examples
        .iter()
        .map(|e| {
            serde_json::json!({
                "frame": e.id,
                "loss_clean": e.batch_loss_clean,
                "loss_attacked": e.batch_loss_attacked,
                "steps": e.steps,
                "objects": e.objects.iter().map(|o| serde_json::json!({
                    "object": o.object, "points_before": o.indices.len(), "points_after": o.points.len(),
                })).collect::<Vec<_>>(),
            })
        })
        .collect();
    let text = serde_json::to_string_pretty(&serde_json::json!({ "method": method.name(), "frames": manifest }))?;
    crashd_io::write_atomic(&a.out.join("manifest.json"), text.as_bytes())?;
    let asr = asr_between(&detector, &frames, &clean, &dets, &classes[class])?;
    let objects = examples.iter().map(|e| e.objects.len()).sum();
    // Timed over the objects attacked now (a reused example took no time); an L2 stage reused from another attack
    // counts with the seconds it took when it was computed.
    let timed = (report.objects > 0).then_some((report.objects, report.seconds + report.stage_seconds));
    summary(&a.out, method.name(), &serde_json::to_value(budget)?, objects, timed, &asr)
}

/// Prints the ASR and writes `OUT/attack.json`.
fn summary(
    out: &std::path::Path,
    method: &str,
    budget: &serde_json::Value,
    objects: usize,
    timed: Option<(usize, f64)>,
    asr: &vfield_core::attack::Asr,
) -> Result<()> {
    let per_object = timed.map(|(n, s)| s / n as f64);
    println!("{}: {}", out.display(), asr.definition());
    if let (Some((n, s)), Some(p)) = (timed, per_object) {
        println!("{method}: {n} objects attacked in {s:.3} s ({p:.6} s per object)");
    }
    let json = serde_json::json!({
        "method": method,
        "budget": budget,
        "objects": objects,
        "objects_timed": timed.map(|(n, _)| n),
        "seconds": timed.map(|(_, s)| s),
        "seconds_per_object": per_object,
        "asr_percent": asr.asr_percent,
        "found_clean": asr.found_clean,
        "missed_after": asr.missed_after,
        "asr": asr.definition(),
    });
    crashd_io::write_atomic(&out.join("attack.json"), serde_json::to_string_pretty(&json)?.as_bytes())?;
    Ok(())
}
