//! `vfield train`: trains the PointPillars detector of a TOML config on a KITTI-format directory, with checkpoints
//! each epoch (a rerun with the same `--out` resumes), validation AP, and weights + metrics + config in the run dir.

use std::path::PathBuf;

use anyhow::{Context, Result};
use vfield_detect::Config;
use vfield_detect::data::load_kitti;
use vfield_detect::train::{TrainOptions, train};

/// Arguments of `vfield train`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// TOML configuration, or a built-in profile name (`kitti`, `small`, `tiny`).
    #[arg(long)]
    pub config: String,
    /// KITTI-format data directory (holding `training/` and `ImageSets/`, or `velodyne/` itself).
    #[arg(long)]
    pub data: PathBuf,
    /// Run directory (created; an existing run with the same config resumes).
    #[arg(long)]
    pub out: PathBuf,
    /// Backend: `flex` (CPU, default) or `wgpu` (needs the `wgpu` feature).
    #[arg(long, default_value = "flex")]
    pub device: String,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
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

/// The autodiff device of a backend name.
pub fn device(name: &str) -> Result<vfield_detect::Device> {
    vfield_detect::train::device_by_name(name).map_err(anyhow::Error::msg).with_context(|| format!("device `{name}`"))
}

pub fn run(a: &Args) -> Result<()> {
    let cfg = load_config(&a.config)?;
    let classes = cfg.model.class_names();
    let limit = cfg.train.max_train_frames;
    let train_frames = load_kitti(&a.data, &cfg.data.train_split, cfg.data.fov_filter, &classes, limit)
        .with_context(|| format!("loading training frames from {}", a.data.display()))?;
    let val = if cfg.data.val_split.is_empty() {
        Vec::new()
    } else {
        load_kitti(&a.data, &cfg.data.val_split, cfg.data.fov_filter, &classes, cfg.train.max_val_frames)
            .with_context(|| format!("loading validation frames from {}", a.data.display()))?
    };
    let samples: Vec<_> = train_frames.into_iter().map(|f| f.sample).collect();
    eprintln!(
        "training `{}` on {} frames ({} validation), {} epochs, batch {}, run dir {}",
        cfg.name,
        samples.len(),
        val.len(),
        cfg.train.epochs,
        cfg.train.batch_size,
        a.out.display()
    );
    let opts = TrainOptions { device: device(&a.device)?.autodiff(), progress: !a.quiet, ..TrainOptions::flex() };
    let report = train(&cfg, &samples, &val, &a.out, &opts).context("training")?;
    if report.resumed_from > 0 {
        eprintln!("resumed after epoch {}", report.resumed_from);
    }
    if report.planned_epochs < cfg.train.epochs {
        eprintln!(
            "the schedule was shortened to {} of {} epochs to fit the time limit of {} s (train.fit_time_limit)",
            report.planned_epochs, cfg.train.epochs, cfg.train.time_limit_s
        );
    }
    for m in &report.history {
        let ap = m.val.get("Car/3d/moderate/R40").or_else(|| m.val.get("Car/3d/all/R40"));
        println!(
            "epoch {:3}  loss {:.4} (cls {:.4} loc {:.4} dir {:.4})  lr {:.2e}  {:.2} frames/s{}",
            m.epoch,
            m.loss,
            m.loss_cls,
            m.loss_loc,
            m.loss_dir,
            m.lr,
            m.frames_per_s,
            ap.map(|v| format!("  Car 3D AP R40 {v:.2}")).unwrap_or_default()
        );
    }
    println!("weights, metrics and config in {}", a.out.display());
    Ok(())
}
