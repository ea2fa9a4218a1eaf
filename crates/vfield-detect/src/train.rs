//! The training loop: AdamW with a one-cycle learning rate, a checkpoint each epoch (weights, optimiser state,
//! progress) written atomically so that a run killed with `kill -9` resumes losing at most the current epoch, a
//! progress bar with loss and throughput, validation AP through vfield-eval, and the run directory layout.
//!
//! Run directory: `config.toml` (resolved), `state.json` (epochs done, history), `metrics.json` (per-epoch
//! losses, learning rate, throughput, validation AP), `checkpoints/epoch_NNNN.{model,optim}.bpk`, `model.bpk`
//! (final weights).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use burn::grad_clipping::GradientClippingConfig;
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use serde::{Deserialize, Serialize};

use crate::augment::{AugmentError, Augmentor, GtDatabase, Sample, SceneAugment};
use crate::config::{AugmentStep, Config, ConfigError};
use crate::data::LabelledFrame;
use crate::detector::{DetectError, PointBatch};
use crate::pointpillars::PointPillars;
use crate::targets::GtBox;
use crate::voxel::PillarGrid;

/// Errors of a training run.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// Configuration.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The detector.
    #[error(transparent)]
    Detect(#[from] DetectError),
    /// Augmentation.
    #[error(transparent)]
    Augment(#[from] AugmentError),
    /// A file of the run directory.
    #[error("{path}: {message}")]
    Run {
        /// The file.
        path: PathBuf,
        /// The cause.
        message: String,
    },
    /// The training set is empty.
    #[error("no training frames")]
    NoData,
    /// The loss became NaN or infinite.
    #[error("epoch {epoch}, step {step}: the loss is not finite ({loss})")]
    Diverged {
        /// Epoch (0-based).
        epoch: usize,
        /// Step in the run.
        step: usize,
        /// The loss.
        loss: f32,
    },
}

/// One epoch's record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochMetrics {
    /// Epoch number (1-based).
    pub epoch: usize,
    /// Mean total loss over the epoch's steps.
    pub loss: f64,
    /// Mean classification loss.
    pub loss_cls: f64,
    /// Mean box loss.
    pub loss_loc: f64,
    /// Mean direction loss.
    pub loss_dir: f64,
    /// Learning rate at the epoch's last step.
    pub lr: f64,
    /// Training frames per second (augmentation, targets, forward, backward, step).
    pub frames_per_s: f64,
    /// Seconds the epoch took.
    pub seconds: f64,
    /// Epochs the schedule planned at the end of this epoch: the configured number, or fewer once the time limit
    /// shortened it (`train.fit_time_limit`).
    #[serde(default)]
    pub planned_epochs: usize,
    /// Validation AP (`class/metric/difficulty/R40`...), when validated this epoch.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub val: std::collections::BTreeMap<String, f64>,
}

/// The resumable state of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunState {
    /// Epochs completed and checkpointed.
    pub epochs_done: usize,
    /// Optimiser steps taken.
    pub steps_done: usize,
    /// Epochs the one-cycle schedule runs over: `train.epochs`, or fewer once the time limit shortened it
    /// (0 in a state written before this field: read as `train.epochs`).
    #[serde(default)]
    pub planned_epochs: usize,
    /// Per-epoch history.
    pub history: Vec<EpochMetrics>,
    /// Checkpoint files of the last epoch, relative to the run directory.
    pub model_file: String,
    /// Optimiser state file, relative to the run directory.
    pub optim_file: String,
}

/// What a finished (or time-limited) run reports.
#[derive(Debug, Clone)]
pub struct TrainReport {
    /// The run's history, resumed epochs included.
    pub history: Vec<EpochMetrics>,
    /// Epoch the run resumed from (0 for a fresh run).
    pub resumed_from: usize,
    /// Epochs the schedule ran over: `train.epochs`, or fewer when the time limit shortened it.
    pub planned_epochs: usize,
    /// The trained model, in inference mode.
    pub model: PointPillars,
}

/// How to run the training.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// The device (an autodiff device; `Device::flex().autodiff()` on CPU).
    pub device: Device,
    /// Draw a progress bar on stderr.
    pub progress: bool,
    /// External augmentation steps (the 3D-VField field augmentation), see [`Augmentor::new`].
    pub externals: Vec<Arc<dyn SceneAugment>>,
    /// Stop after this many epochs in this call (tests of resumption); `None`: run to the configured end.
    pub stop_after_epochs: Option<usize>,
}

impl TrainOptions {
    /// CPU training on burn-flex.
    #[must_use]
    pub fn flex() -> Self {
        Self { device: Device::flex().autodiff(), progress: false, externals: Vec::new(), stop_after_epochs: None }
    }
}

/// The (non-autodiff) device of a backend name: `flex` always; `wgpu` with the `wgpu` feature; `cpu` (burn's
/// CubeCL/LLVM CPU backend) with the `cpu` feature. Never `Device::default()`, which prefers wgpu when compiled in.
///
/// # Errors
/// A message naming the backends this build has.
pub fn device_by_name(name: &str) -> Result<Device, String> {
    match name {
        "flex" => Ok(Device::flex()),
        #[cfg(feature = "wgpu")]
        "wgpu" => Ok(Device::wgpu(burn::prelude::DeviceKind::DefaultDevice)),
        #[cfg(feature = "cpu")]
        "cpu" => Ok(Device::cpu()),
        other => Err(format!(
            "unknown or not compiled-in backend `{other}` (this build has: flex{}{})",
            if cfg!(feature = "wgpu") { ", wgpu" } else { "" },
            if cfg!(feature = "cpu") { ", cpu" } else { "" }
        )),
    }
}

/// The one-cycle learning rate at step `step` of `total` (OpenPCDet `OneCycle`: cosine from `lr_max / div` up to
/// `lr_max` over `pct_start`, then cosine down to `lr_max / div / final_div`).
#[must_use]
pub fn one_cycle_lr(cfg: &crate::config::TrainConfig, step: usize, total: usize) -> f64 {
    let total = total.max(1) as f64;
    let low = cfg.lr_max / cfg.div_factor.max(1e-12);
    let end = low / cfg.final_div_factor.max(1e-12);
    let warm = (cfg.pct_start * total).max(1.0);
    let s = step as f64;
    let cos = |start: f64, stop: f64, pct: f64| {
        stop + (start - stop) / 2.0 * ((std::f64::consts::PI * pct.clamp(0.0, 1.0)).cos() + 1.0)
    };
    if s < warm { cos(low, cfg.lr_max, s / warm) } else { cos(cfg.lr_max, end, (s - warm) / (total - warm).max(1.0)) }
}

fn run_err(path: &Path, e: impl std::fmt::Display) -> TrainError {
    TrainError::Run { path: path.to_path_buf(), message: e.to_string() }
}

fn write_json<T: Serialize>(path: &Path, v: &T) -> Result<(), TrainError> {
    let text = serde_json::to_string_pretty(v).map_err(|e| run_err(path, e))?;
    crashd_io::write_atomic(path, text.as_bytes()).map_err(|e| run_err(path, e))
}

/// The epochs a time-limited schedule plans after `done` epochs, `epochs_timed` of which took `elapsed_s` in
/// this call: `done` plus the whole epochs of the mean length that fit in what is left of `limit_s`, at most
/// `configured` (and never fewer than `done`; the configured number while nothing has been timed).
fn plan_epochs(configured: usize, done: usize, elapsed_s: f64, epochs_timed: usize, limit_s: f64) -> usize {
    let per_epoch = elapsed_s / epochs_timed.max(1) as f64;
    if per_epoch.is_nan() || per_epoch <= 0.0 {
        return configured.max(done); // nothing timed yet: nothing to fit
    }
    let left = limit_s - elapsed_s;
    let fits = if left > 0.0 {
        let n = (left / per_epoch).floor();
        if n.is_finite() { n as usize } else { usize::MAX }
    } else {
        0
    };
    configured.min(done.saturating_add(fits)).max(done)
}

/// Seed of sample `i` in epoch `e`: independent of batching and thread count.
fn sample_seed(seed: u64, epoch: usize, i: usize) -> u64 {
    let mut r = vfield_geom::rng::SplitMix64::new(seed ^ ((epoch as u64) << 32) ^ (i as u64).wrapping_mul(0x9E37_79B9));
    r.next_u64()
}

fn optimizer(cfg: &crate::config::TrainConfig) -> ModuleOptimizer {
    let clip = (cfg.grad_clip_norm > 0.0).then_some(GradientClippingConfig::Norm(cfg.grad_clip_norm));
    AdamWConfig::new()
        .with_beta_1(cfg.beta1)
        .with_beta_2(cfg.beta2)
        .with_weight_decay(cfg.weight_decay)
        .with_grad_clipping(clip)
        .init()
}

/// Trains PointPillars under `cfg` on `train` (validated on `val` every `train.val_every` epochs and at the end),
/// writing the run to `run_dir`. A run directory with a `state.json` resumes, provided its `config.toml` equals
/// `cfg`.
///
/// # Errors
/// [`TrainError`] naming the file or step that failed.
pub fn train(
    cfg: &Config,
    train: &[Sample],
    val: &[LabelledFrame],
    run_dir: &Path,
    opts: &TrainOptions,
) -> Result<TrainReport, TrainError> {
    if train.is_empty() {
        return Err(TrainError::NoData);
    }
    std::fs::create_dir_all(run_dir.join("checkpoints")).map_err(|e| run_err(run_dir, e))?;
    let cfg_path = run_dir.join("config.toml");
    let state_path = run_dir.join("state.json");
    let device = opts.device.clone();
    device.seed(cfg.train.seed);
    let mut model = PointPillars::new(&cfg.model, &device)?.with_post(cfg.post.clone());
    let mut optim = optimizer(&cfg.train);
    let mut state = RunState {
        epochs_done: 0,
        steps_done: 0,
        planned_epochs: cfg.train.epochs,
        history: Vec::new(),
        model_file: String::new(),
        optim_file: String::new(),
    };
    if state_path.exists() {
        let saved = Config::load(&cfg_path)?;
        if saved != *cfg {
            return Err(run_err(&cfg_path, "the run directory holds a different configuration; use a new --out"));
        }
        let text = std::fs::read_to_string(&state_path).map_err(|e| run_err(&state_path, e))?;
        state = serde_json::from_str(&text).map_err(|e| run_err(&state_path, e))?;
        if state.epochs_done > 0 {
            model = model.load(&run_dir.join(&state.model_file))?;
            let optim_path = run_dir.join(&state.optim_file);
            optim = optim.load(&optim_path).map_err(|e| run_err(&optim_path, format!("{e:?}")))?;
        }
    } else {
        cfg.save(&cfg_path)?;
    }
    let resumed_from = state.epochs_done;
    if state.planned_epochs == 0 || state.planned_epochs > cfg.train.epochs {
        state.planned_epochs = cfg.train.epochs;
    }

    let class_names = cfg.model.class_names();
    let grid = PillarGrid::new(&cfg.model.voxel);
    let needs_db = cfg.augment.iter().any(|s| matches!(s, AugmentStep::GtSampling { .. }));
    let db = needs_db.then(|| Arc::new(GtDatabase::build(train)));
    let augmentor = Augmentor::new(&cfg.augment, grid, &class_names, db, opts.externals.clone())?;

    let bs = cfg.train.batch_size.max(1);
    let steps_per_epoch = train.len().div_ceil(bs);
    let planned_steps = steps_per_epoch * state.planned_epochs;
    let bar = if opts.progress {
        indicatif::ProgressBar::new(planned_steps as u64)
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} steps  {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_position(state.steps_done as u64);
    let started = Instant::now();
    let mut epochs_this_call = 0usize;
    while state.epochs_done < state.planned_epochs {
        if opts.stop_after_epochs.is_some_and(|n| epochs_this_call >= n) {
            break;
        }
        let epoch = state.epochs_done;
        let t0 = Instant::now();
        let mut order: Vec<usize> = (0..train.len()).collect();
        vfield_geom::rng::SplitMix64::new(cfg.train.seed ^ (epoch as u64).wrapping_mul(0xA24B_AED4_963E_E407))
            .shuffle(&mut order);
        let (mut sum, mut sum_cls, mut sum_loc, mut sum_dir) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        let mut lr = 0.0;
        for chunk in order.chunks(bs) {
            use rayon::prelude::*;
            let batch: Result<Vec<Sample>, AugmentError> = chunk
                .par_iter()
                .map(|&i| {
                    let mut s = train[i].clone();
                    augmentor.apply(&mut s, sample_seed(cfg.train.seed, epoch, i))?;
                    Ok(s)
                })
                .collect();
            let batch = batch?;
            let frames: Vec<Vec<[f32; 4]>> = batch.iter().map(|s| s.points.clone()).collect();
            let gt: Vec<Vec<GtBox>> = batch
                .iter()
                .map(|s| s.boxes.iter().zip(&s.classes).map(|(b, c)| GtBox::from_box3(b, *c)).collect())
                .collect();
            let targets = model.targets(&gt);
            let (out, _) = model.forward_raw(&PointBatch { frames: &frames, training: true }, None)?;
            let parts = model.loss(&out, &targets);
            let scalar = |t: &Tensor<1>| t.clone().into_scalar::<f32>();
            let (l, lc, ll, ld) = (scalar(&parts.total), scalar(&parts.cls), scalar(&parts.loc), scalar(&parts.dir));
            if !l.is_finite() {
                return Err(TrainError::Diverged { epoch, step: state.steps_done, loss: l });
            }
            lr = one_cycle_lr(&cfg.train, state.steps_done, steps_per_epoch * state.planned_epochs);
            let grads = GradientsParams::from_grads(parts.total.backward(), &model);
            model = optim.step(lr, model, grads);
            state.steps_done += 1;
            sum += f64::from(l);
            sum_cls += f64::from(lc);
            sum_loc += f64::from(ll);
            sum_dir += f64::from(ld);
            let el = t0.elapsed().as_secs_f64().max(1e-9);
            bar.set_message(format!(
                "epoch {}/{}  loss {l:.4} (cls {lc:.4} loc {ll:.4} dir {ld:.4})  {:.2} frames/s",
                epoch + 1,
                state.planned_epochs,
                (state.steps_done - steps_per_epoch * epoch) as f64 * bs as f64 / el
            ));
            bar.inc(1);
        }
        let seconds = t0.elapsed().as_secs_f64();
        if cfg.train.fit_time_limit && cfg.train.time_limit_s > 0.0 {
            // Recomputed every epoch from the mean so far, so a slow first epoch does not cut the plan for good.
            state.planned_epochs = plan_epochs(
                cfg.train.epochs,
                epoch + 1,
                started.elapsed().as_secs_f64(),
                epochs_this_call + 1,
                cfg.train.time_limit_s,
            );
            bar.set_length((steps_per_epoch * state.planned_epochs) as u64);
        }
        let n = steps_per_epoch.max(1) as f64;
        let mut m = EpochMetrics {
            epoch: epoch + 1,
            loss: sum / n,
            loss_cls: sum_cls / n,
            loss_loc: sum_loc / n,
            loss_dir: sum_dir / n,
            lr,
            frames_per_s: train.len() as f64 / seconds.max(1e-9),
            seconds,
            planned_epochs: state.planned_epochs,
            val: Default::default(),
        };
        let last = epoch + 1 == state.planned_epochs;
        let time_up = cfg.train.time_limit_s > 0.0 && started.elapsed().as_secs_f64() >= cfg.train.time_limit_s;
        let due = cfg.train.val_every > 0 && (epoch + 1).is_multiple_of(cfg.train.val_every);
        if !val.is_empty() && (due || last || time_up) {
            let inference = model.valid();
            let dets = crate::evaluate::predict_frames(&inference, val, bs)?;
            let e = crate::evaluate::evaluate(val, &dets, &class_names, None).map_err(|msg| run_err(run_dir, msg))?;
            m.val = crate::evaluate::summary(&e);
        }
        // Checkpoint: weights and optimiser first, then the state that points at them (rename is atomic).
        let model_file = format!("checkpoints/epoch_{:04}.model.bpk", epoch + 1);
        let optim_file = format!("checkpoints/epoch_{:04}.optim.bpk", epoch + 1);
        model.save(&run_dir.join(&model_file))?;
        let optim_path = run_dir.join(&optim_file);
        let tmp = optim_path.with_extension("tmp");
        optim.save(&tmp).map_err(|e| run_err(&tmp, format!("{e:?}")))?;
        std::fs::rename(&tmp, &optim_path).map_err(|e| run_err(&optim_path, e))?;
        let old = (state.model_file.clone(), state.optim_file.clone());
        state.epochs_done = epoch + 1;
        state.history.push(m);
        state.model_file = model_file;
        state.optim_file = optim_file;
        write_json(&state_path, &state)?;
        write_json(&run_dir.join("metrics.json"), &state.history)?;
        // The previous checkpoint is no longer referenced.
        for f in [old.0, old.1] {
            if !f.is_empty() {
                let _ = std::fs::remove_file(run_dir.join(f));
            }
        }
        epochs_this_call += 1;
        if time_up {
            break;
        }
    }
    bar.finish_and_clear();
    let final_model = model.valid();
    final_model.save(&run_dir.join("model.bpk"))?;
    Ok(TrainReport { history: state.history, resumed_from, planned_epochs: state.planned_epochs, model: final_model })
}

/// Loads the trained model of a run directory (its `config.toml` and `model.bpk`, or the last checkpoint when the
/// run has not finished) on `device`.
///
/// # Errors
/// [`TrainError`] naming the missing or unreadable file.
pub fn load_run(run_dir: &Path, device: &Device) -> Result<(Config, PointPillars), TrainError> {
    let cfg = Config::load(&run_dir.join("config.toml"))?;
    let model = PointPillars::new(&cfg.model, device)?.with_post(cfg.post.clone());
    let final_path = run_dir.join("model.bpk");
    let path = if final_path.exists() {
        final_path
    } else {
        let state_path = run_dir.join("state.json");
        let text = std::fs::read_to_string(&state_path).map_err(|e| run_err(&state_path, e))?;
        let state: RunState = serde_json::from_str(&text).map_err(|e| run_err(&state_path, e))?;
        run_dir.join(state.model_file)
    };
    Ok((cfg, model.load(&path)?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_limited_plans_fit_the_epochs_left() {
        // 3 epochs in 300 s of a 1000 s limit: 7 more of 100 s fit -> 10 of 20.
        assert_eq!(plan_epochs(20, 3, 300.0, 3, 1000.0), 10);
        // 7 more fit, but only 4 are configured.
        assert_eq!(plan_epochs(7, 3, 300.0, 3, 1000.0), 7);
        // 699 s left at 100 s per epoch: 6 whole epochs.
        assert_eq!(plan_epochs(20, 3, 301.0, 3, 1000.0), 9);
        // Out of time, or timed nothing yet: stop at what is done.
        assert_eq!(plan_epochs(20, 3, 1200.0, 3, 1000.0), 3);
        assert_eq!(plan_epochs(20, 3, 0.0, 0, 1000.0), 20);
        // A resumed call times only its own epochs: 1 epoch of 50 s in this call, 950 s left -> 19 more.
        assert_eq!(plan_epochs(40, 10, 50.0, 1, 1000.0), 29);
    }

    #[test]
    fn one_cycle_shape() {
        let c = crate::config::TrainConfig::default();
        let total = 1000;
        let lrs: Vec<f64> = (0..total).map(|s| one_cycle_lr(&c, s, total)).collect();
        assert!((lrs[0] - c.lr_max / 10.0).abs() < 1e-9);
        let peak = lrs.iter().copied().fold(0.0, f64::max);
        assert!((peak - c.lr_max).abs() < 1e-6);
        assert!(lrs[total - 1] < c.lr_max / 10.0 / 100.0);
        let argmax = lrs.iter().position(|v| *v == peak).unwrap();
        assert!((argmax as f64 - 400.0).abs() <= 1.0);
    }
}
