//! `vfield train`: trains the PointPillars detector of a TOML config on a dataset directory (KITTI, CrashD or
//! Waymo KITTI-format), with checkpoints each epoch (a rerun with the same `--out` resumes), validation AP, and
//! weights + metrics + config in the run dir. The progress bar is drawn here, from the trainer's observer.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use vfield_detect::Config;
use vfield_detect::data::{LoadOptions, Loaded, load};
use vfield_detect::run::train::{EpochMetrics, ExistingRun, StepProgress, TrainObserver, TrainOptions, train};

/// Arguments of `vfield train`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// TOML configuration, or a built-in profile name (`kitti`, `small`, `tiny`).
    #[arg(long)]
    pub config: String,
    /// Dataset directory: KITTI-format (holding `training/` and `ImageSets/`, or `velodyne/` itself), Waymo in
    /// KITTI format, or CrashD.
    #[arg(long)]
    pub data: PathBuf,
    /// Run directory (created). One that already holds a run is refused unless `--resume` is given.
    #[arg(long)]
    pub out: PathBuf,
    /// Continue the run in `--out` where its last checkpoint left it (a finished run is left as it is; with a
    /// larger `--epochs` it is extended). Without a run there, training starts fresh.
    #[arg(long)]
    pub resume: bool,
    /// Epochs to train (`train.epochs` of the config).
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Frames per batch (`train.batch_size` of the config).
    #[arg(long)]
    pub batch_size: Option<usize>,
    /// Override one config value, as mmdetection3d's `--cfg-options`: a dotted key and a TOML value, e.g.
    /// `--set train.lr_max=0.001 --set data.val_split=test --set augment.3.range=[0.9,1.1]`. Repeatable; an
    /// unknown key is an error. Applied before `--epochs` and `--batch-size`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Backend: `flex` (CPU, default) or `wgpu` (needs the `wgpu` feature).
    #[arg(long, default_value = "flex")]
    pub device: String,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Train on frames without a label file or calibration (as frames with no object) instead of refusing them.
    #[arg(long)]
    pub allow_unlabelled: bool,
}

/// Loads a config file, or a built-in profile when no such file exists.
pub fn load_config(spec: &str) -> Result<Config> {
    let path = PathBuf::from(spec);
    if path.exists() {
        Config::load(&path).with_context(|| format!("reading config {}", path.display()))
    } else {
        Config::builtin(spec).with_context(|| format!("{spec} is neither a file nor a built-in profile"))
    }
}

/// The (non-autodiff) device of a backend name.
pub fn device(name: &str) -> Result<vfield_detect::Device> {
    Ok(vfield_detect::run::device::device_by_name(name)?)
}

/// How [`load_split`] reads a dataset.
#[derive(Debug, Clone, Copy)]
pub struct Frames<'a> {
    /// `ImageSets/<split>.txt` (empty: every frame).
    pub split: &'a str,
    /// Drop points outside the camera's field of view.
    pub fov_filter: bool,
    /// The detected classes.
    pub classes: &'a [String],
    /// At most this many frames (0: all).
    pub limit: usize,
    /// A frame without labels or calibration is an error.
    pub require_annotations: bool,
}

/// The frames of a split of the dataset at `data`, whatever its layout; the loaders' warnings are printed.
pub fn load_split(data: &Path, f: &Frames<'_>) -> Result<Loaded> {
    let split = f.split;
    let opts = crashd_io::layout::OpenOptions {
        split: (!split.is_empty()).then(|| split.to_string()),
        require_annotations: f.require_annotations,
        transfer: None,
    };
    let opened = crashd_io::layout::open_with(data, &opts)
        .with_context(|| format!("opening {} (split `{split}`)", data.display()))?;
    for p in &opened.problems {
        eprintln!("warning: {p}");
    }
    for w in &opened.warnings {
        eprintln!("warning: {}: {}", w.frame, w.warning);
    }
    let name = format!("{} (split `{split}`)", data.display());
    let lo = LoadOptions { class_names: f.classes, fov_filter: f.fov_filter, limit: f.limit };
    let loaded = load(&*opened.source, &name, &lo)?;
    print_warnings(&loaded.warnings);
    Ok(loaded)
}

/// Prints loader warnings, at most ten and a count of the rest.
pub fn print_warnings(warnings: &[String]) {
    for w in warnings.iter().take(10) {
        eprintln!("warning: {w}");
    }
    if warnings.len() > 10 {
        eprintln!("warning: ... and {} more", warnings.len() - 10);
    }
}

/// Draws the trainer's progress: a bar on a terminal, one flushed line per epoch otherwise (a log file).
struct Progress {
    bar: Option<indicatif::ProgressBar>,
}

impl Progress {
    fn new(quiet: bool) -> Self {
        let bar = (!quiet && std::io::stderr().is_terminal()).then(|| {
            let b = indicatif::ProgressBar::new(0);
            b.set_style(
                indicatif::ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} steps  {msg}")
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            b
        });
        Self { bar }
    }
}

impl TrainObserver for Progress {
    fn started(&mut self, resumed_from: usize, steps_done: usize, planned_steps: usize) {
        if resumed_from > 0 {
            eprintln!("resuming after epoch {resumed_from}");
        }
        if let Some(b) = &self.bar {
            b.set_length(planned_steps as u64);
            b.set_position(steps_done as u64);
        }
    }

    fn step(&mut self, p: &StepProgress) {
        if let Some(b) = &self.bar {
            let [l, lc, ll, ld] = p.loss;
            b.set_length(p.planned_steps as u64);
            b.set_position(p.steps_done as u64);
            b.set_message(format!(
                "epoch {}/{}  loss {l:.4} (cls {lc:.4} loc {ll:.4} dir {ld:.4})  {:.2} frames/s",
                p.epoch + 1,
                p.planned_epochs,
                p.frames_per_s
            ));
        }
    }

    fn epoch(&mut self, m: &EpochMetrics) {
        let line = epoch_line(m);
        match &self.bar {
            Some(b) => b.println(line),
            None => {
                let mut err = std::io::stderr().lock();
                // A log that cannot be written to is no reason to stop training.
                let _ = writeln!(err, "{line}").and_then(|()| err.flush());
            }
        }
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

fn epoch_line(m: &EpochMetrics) -> String {
    let ap = m.val.get("Car/3d/moderate/R40").or_else(|| m.val.get("Car/3d/all/R40"));
    format!(
        "epoch {:3}/{}  loss {:.4} (cls {:.4} loc {:.4} dir {:.4})  lr {:.2e}  {:.2} frames/s  {:.1} s{}",
        m.epoch,
        m.planned_epochs,
        m.loss,
        m.loss_cls,
        m.loss_loc,
        m.loss_dir,
        m.lr,
        m.frames_per_s,
        m.seconds,
        ap.map(|v| format!("  Car 3D AP R40 {v:.2}")).unwrap_or_default()
    )
}

/// The config of `--config` with the command line's `--set`, `--epochs` and `--batch-size` applied.
fn resolved_config(a: &Args) -> Result<Config> {
    let mut sets = a.set.clone();
    sets.extend(a.epochs.map(|n| format!("train.epochs={n}")));
    sets.extend(a.batch_size.map(|n| format!("train.batch_size={n}")));
    Ok(load_config(&a.config)?.with_overrides(&sets)?)
}

pub fn run(a: &Args) -> Result<()> {
    let cfg = resolved_config(a)?;
    let classes = cfg.model.class_names();
    let base = Frames {
        split: &cfg.data.train_split,
        fov_filter: cfg.data.fov_filter,
        classes: &classes,
        limit: cfg.train.max_train_frames,
        require_annotations: !a.allow_unlabelled,
    };
    let train_frames =
        load_split(&a.data, &base).with_context(|| format!("loading the training frames from {}", a.data.display()))?;
    let val = if cfg.data.val_split.is_empty() {
        Vec::new()
    } else {
        load_split(&a.data, &Frames { split: &cfg.data.val_split, limit: cfg.train.max_val_frames, ..base })
            .with_context(|| format!("loading the validation frames from {}", a.data.display()))?
            .frames
    };
    let samples: Vec<_> = train_frames.frames.into_iter().map(|f| f.sample).collect();
    eprintln!(
        "training `{}` on {} frames ({} validation), {} epochs, batch {}, run dir {}",
        cfg.name,
        samples.len(),
        val.len(),
        cfg.train.epochs,
        cfg.train.batch_size,
        a.out.display()
    );
    let externals = adversarial_steps(&cfg, &samples, &a.device)?;
    let opts = TrainOptions {
        device: device(&a.device)?.autodiff(),
        externals,
        data_source: format!("{} (split `{}`)", a.data.display(), cfg.data.train_split),
        existing: if a.resume { ExistingRun::Resume } else { ExistingRun::Refuse },
        ..TrainOptions::flex()
    };
    let mut progress = Progress::new(a.quiet);
    let report = train(&cfg, &samples, &val, &a.out, &opts, &mut progress)
        .with_context(|| format!("training into {}", a.out.display()))?;
    drop(progress);
    if report.planned_epochs < cfg.train.epochs {
        eprintln!(
            "the schedule was shortened to {} of {} epochs to fit the time limit of {} s (train.fit_time_limit)",
            report.planned_epochs, cfg.train.epochs, cfg.train.time_limit_s
        );
    }
    for m in &report.history {
        println!("{}", epoch_line(m));
    }
    println!("weights, metrics and config in {}", a.out.display());
    Ok(())
}

/// The config's `adversarial` steps, each with its cache of adversarial examples of every training frame made
/// complete first (against the detector the step names; what is cached already is reused).
fn adversarial_steps(
    cfg: &Config,
    samples: &[vfield_detect::Sample],
    device_name: &str,
) -> Result<Vec<std::sync::Arc<dyn vfield_detect::augment::SceneAugment>>> {
    use vfield_core::adversarial::{CacheSpec, prepare};
    use vfield_core::baselines::{Budget, Method};
    let mut out: Vec<std::sync::Arc<dyn vfield_detect::augment::SceneAugment>> = Vec::new();
    for step in &cfg.augment {
        let vfield_detect::config::AugmentStep::Adversarial { method, detector, cache, fraction, iterations } = step
        else {
            continue;
        };
        let method = Method::from_name(method)?;
        let dev = device(device_name)?.autodiff();
        let (dcfg, frozen) = vfield_detect::run::train::load_run(detector, &dev)
            .with_context(|| format!("loading the detector {} of the adversarial step", detector.display()))?;
        let classes = dcfg.model.class_names();
        let Some(class) = classes.iter().position(|c| c == "Car") else {
            anyhow::bail!("the adversarial step's detector {} does not detect Car ({classes:?})", detector.display());
        };
        let (weights, _) = vfield_detect::run::train::run_weights(detector)?;
        let mut budget = Budget { batch_size: dcfg.train.batch_size, ..Budget::default() };
        if let Some(n) = iterations {
            budget.iterations = *n;
        }
        let spec = CacheSpec {
            method,
            budget,
            class: classes[class].clone(),
            detector_sha256: vfield_core::learn::file_sha256(&weights)?,
        };
        let refs: Vec<&vfield_detect::Sample> = samples.iter().collect();
        let (report, examples) = prepare(&frozen, &refs, class, &spec, cache, &mut |done, total| {
            eprintln!("adversarial:{}: {done} / {total} training frames attacked", method.name());
        })
        .with_context(|| format!("preparing the adversarial examples ({}) in {}", method.name(), cache.display()))?;
        eprintln!(
            "adversarial:{}: {} examples computed ({} batches from a kept L2 stage), {} reused, in {}",
            method.name(),
            report.computed,
            report.stages_reused,
            report.reused,
            report.folder.display()
        );
        out.push(std::sync::Arc::new(examples.into_step(*fraction)?));
    }
    Ok(out)
}
