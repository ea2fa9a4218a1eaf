//! Learning the fields (Sec. 3.1-3.2, supp. implementation details): for each variant `n`, its G fields start
//! uniform in `+-init`, and every epoch walks the training frames in the variant's own order; each step deforms
//! every eligible object of its frames with the field of its group, runs the frozen detector, back-propagates
//! `L_adv` to the displacements, takes the fields' gradient through their plans, and moves each field by one
//! Adam step followed by the L-inf projection. A variant is checkpointed after every epoch (atomically), so a
//! killed run resumes losing at most the epoch in progress.

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::prelude::*;
use nalgebra::Point3;
use serde::{Deserialize, Serialize};
use vfield_bank::{BankMeta, DetectorInfo, FieldBank, Shard, ShardSpec, VariantStats};
use vfield_detect::{DetectError, Detector, Frozen, LabelledFrame, PointBatch, Sample};
use vfield_geom::rng::SplitMix64;
use vfield_geom::{Bins, FieldError, FieldIndex, FieldParams, Variant, VectorField};

use crate::adam::{AdamConfig, AdamState};
use crate::attack::{asr_between, deformed_frames};
use crate::config::{Config, ConfigError, LearnConfig};
use crate::loss::{AdvLossSpec, adversarial_loss};
use crate::scenes::{Scene, grouping_values, plan_scenes};

/// Errors of learning.
#[derive(Debug, thiserror::Error)]
pub enum LearnError {
    /// The configuration.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The detector.
    #[error(transparent)]
    Detect(#[from] DetectError),
    /// A field that does not fit its lattice.
    #[error("field: {0}")]
    Field(#[from] FieldError),
    /// The bank.
    #[error(transparent)]
    Bank(#[from] vfield_bank::BankError),
    /// Evaluating the attack.
    #[error(transparent)]
    Attack(#[from] crate::attack::AttackError),
    /// The class is not one the detector detects.
    #[error("class `{class}` is not one of the detector's classes {names:?}")]
    NoClass {
        /// The class asked for.
        class: String,
        /// The detector's.
        names: Vec<String>,
    },
    /// The detector is not on an autodiff device, so no gradient reaches the displacements.
    #[error("the detector lives on {device:?}, which has no autodiff: load it on `device.autodiff()`")]
    NotAutodiff {
        /// Its device.
        device: String,
    },
    /// No training frame holds an object to deform.
    #[error("no training frame holds a `{class}` with at least {min_points} points: nothing to learn from")]
    NoTargets {
        /// The class.
        class: String,
        /// The point threshold.
        min_points: usize,
    },
    /// A checkpoint file.
    #[error("{path}: {message}")]
    Checkpoint {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

/// One epoch of one variant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    /// The variant.
    pub variant: usize,
    /// Epoch, 1-based.
    pub epoch: usize,
    /// `L_adv` summed over the epoch's steps, divided by the objects deformed: the mean loss per object.
    pub l_adv: f64,
    /// Objects deformed in the epoch.
    pub objects: usize,
    /// Proposals that took part in the loss.
    pub proposals: usize,
    /// Seconds the epoch's steps took (without the ASR).
    pub seconds: f64,
    /// ASR after the epoch on the first `asr_frames` validation frames (`[learn] epoch_val_frames`, the same
    /// frames every epoch), percent, when measured.
    pub asr: Option<f64>,
    /// The frames `asr` was measured on (0 when it was not).
    pub asr_frames: usize,
    /// ASR on all the validation frames, percent: measured after a variant's last epoch only.
    pub final_asr: Option<f64>,
}

/// What a learning run reports as it goes; every method has an empty default.
pub trait LearnObserver {
    /// A step of variant `variant` ended (`step` of `steps` in the epoch).
    fn step(&mut self, variant: usize, epoch: usize, step: usize, steps: usize) {
        let _ = (variant, epoch, step, steps);
    }
    /// An epoch ended (and was checkpointed).
    fn epoch(&mut self, record: &EpochRecord) {
        let _ = record;
    }
}

/// An observer that ignores everything.
#[derive(Debug, Clone, Copy, Default)]
pub struct Quiet;

impl LearnObserver for Quiet {}

/// Where and how a run learns.
#[derive(Debug, Clone)]
pub struct LearnOptions {
    /// Checkpoints go to `run_dir/variant_NN.ckpt`.
    pub run_dir: PathBuf,
    /// The variants this process learns.
    pub shard: ShardSpec,
    /// The detector (recorded in the bank; its hash guards resumption).
    pub detector: DetectorInfo,
    /// The sensor origin (the origin for KITTI).
    pub origin: Point3<f64>,
    /// Stop after this many epochs in this call, across variants (tests of resumption); `None`: to the end.
    pub stop_after_epochs: Option<usize>,
}

/// A variant's state, as checkpointed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Checkpoint {
    /// What the run learns from (config, detector, frames); a checkpoint of another run is refused.
    fingerprint: String,
    variant: usize,
    epochs_done: usize,
    finished: bool,
    fields: Vec<Vec<[f32; 3]>>,
    adam: Vec<(Vec<f64>, Vec<f64>, u64)>,
    history: Vec<EpochRecord>,
}

/// One learned variant.
#[derive(Debug, Clone, PartialEq)]
pub struct VariantResult {
    /// Its index.
    pub variant: usize,
    /// Its G fields.
    pub fields: Vec<VectorField>,
    /// Its epochs.
    pub history: Vec<EpochRecord>,
    /// How it ended.
    pub stats: VariantStats,
}

/// What [`learn`] produced: the variants of this shard and the bank's metadata.
#[derive(Debug, Clone)]
pub struct LearnOutput {
    /// The bank's metadata, `stats` of this shard's variants.
    pub meta: BankMeta,
    /// This shard's variants, ascending.
    pub variants: Vec<VariantResult>,
    /// The shard learned.
    pub shard: ShardSpec,
}

impl LearnOutput {
    /// The shard file's content.
    #[must_use]
    pub fn shard(&self) -> Shard {
        Shard {
            spec: self.shard,
            meta: self.meta.clone(),
            variants: self.variants.iter().map(|v| v.variant).collect(),
            fields: self.variants.iter().map(|v| v.fields.clone()).collect(),
        }
    }

    /// The whole bank (an unsharded run).
    ///
    /// # Errors
    /// [`vfield_bank::BankError::Merge`] when this run learned only a share of the variants.
    pub fn bank(&self) -> Result<FieldBank, vfield_bank::BankError> {
        vfield_bank::merge(&[(PathBuf::from("<this run>"), self.shard())])
    }
}

/// The seed of variant `n`.
#[must_use]
pub fn variant_seed(seed: u64, n: usize) -> u64 {
    SplitMix64::new(seed ^ (n as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15)).next_u64()
}

/// A variant's initial fields: uniform in `+-amplitude`, one seed per group.
#[must_use]
pub fn initial_fields(index: &FieldIndex, groups: usize, amplitude: f64, seed: u64) -> Vec<VectorField> {
    (0..groups)
        .map(|g| VectorField::random_uniform(index.lattice(), amplitude, SplitMix64::new(seed ^ g as u64).next_u64()))
        .collect()
}

/// sha256 of bytes, lower-case hex (weights, cache keys, `vfield augment`'s bank fingerprint).
#[must_use]
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// sha256 of a file, hex (the detector's weights, for the bank).
///
/// # Errors
/// [`LearnError::Checkpoint`] naming the file when it cannot be read.
pub fn file_sha256(path: &Path) -> Result<String, LearnError> {
    let bytes =
        std::fs::read(path).map_err(|e| LearnError::Checkpoint { path: path.to_path_buf(), message: e.to_string() })?;
    Ok(sha256_hex(&bytes))
}

/// One field-learning step on a batch of scenes (what every step of [`learn`] does): the scenes deformed by
/// `fields` (`fields[g]` for the targets of group `g`), the frozen detector's forward, `L_adv`, its gradient back
/// to the displacements, the fields' gradients through the plans, and one Adam step with the L-inf projection for
/// each field that had an object in the batch. Returns `L_adv` and the proposals it took.
///
/// # Errors
/// [`LearnError`] from the detector, a field of another lattice, or a detector without autodiff.
pub fn field_step<D: Detector>(
    detector: &Frozen<D>,
    scenes: &[&Scene],
    fields: &mut [VectorField],
    adam: &mut [AdamState],
    spec: &AdvLossSpec,
    adam_cfg: &AdamConfig,
    eps: f64,
) -> Result<(f64, usize), LearnError> {
    let roots = fields.first().map_or(0, |f| f.vectors.len());
    let (loss, proposals, grads) = batch_gradients(detector, scenes, fields, spec, roots)?;
    for (gi, g) in grads.iter().enumerate() {
        if let (Some(g), Some(state), Some(field)) = (g, adam.get_mut(gi), fields.get_mut(gi)) {
            state.step(adam_cfg, field, g, eps);
        }
    }
    Ok((loss, proposals))
}

/// One batch: `L_adv` of the scenes deformed by `fields`, the proposals it took, and per group the gradient
/// (`None` for groups without an object in the batch).
#[allow(clippy::type_complexity)]
fn batch_gradients<D: Detector>(
    detector: &Frozen<D>,
    scenes: &[&Scene],
    fields: &[VectorField],
    spec: &AdvLossSpec,
    roots: usize,
) -> Result<(f64, usize, Vec<Option<Vec<f64>>>), LearnError> {
    let device = detector.device();
    let frames: Vec<Vec<[f32; 4]>> = scenes.iter().map(|s| s.points.clone()).collect();
    let mut flat = Vec::with_capacity(3 * frames.iter().map(Vec::len).sum::<usize>());
    for s in scenes {
        flat.extend(s.displacements(fields)?);
    }
    let n = flat.len() / 3;
    let disp = Tensor::<2>::from_data(TensorData::new(flat, [n, 3]), &device).require_grad();
    let proposals = detector.forward(&PointBatch::new(&frames), Some(disp.clone()))?;
    let targets: Vec<_> = scenes.iter().map(|s| s.target_boxes()).collect();
    let loss = adversarial_loss(detector, &proposals, &targets, spec)?;
    let mut touched = vec![false; fields.len()];
    for t in scenes.iter().flat_map(|s| &s.targets) {
        touched[t.group] = true;
    }
    let mut acc: Vec<Vec<f64>> = touched.iter().map(|&t| if t { vec![0.0; 3 * roots] } else { Vec::new() }).collect();
    if loss.proposals > 0 {
        let g = loss.value.backward();
        let Some(grad) = disp.grad(&g) else {
            return Err(LearnError::NotAutodiff { device: format!("{device:?}") });
        };
        let grad = DetectError::read("displacement gradient", grad.reshape([1, n, 3]))?;
        let mut offset = 0;
        for s in scenes {
            let rows = 3 * s.points.len();
            s.field_gradients(fields, &grad[offset..offset + rows], &mut acc)?;
            offset += rows;
        }
    }
    // Nothing scored above the threshold near the objects: the loss is 0 and so is every gradient (a step
    // with a zero gradient still moves a field by its momentum, as Adam does).
    let grads = touched.into_iter().zip(acc).map(|(t, a)| t.then_some(a)).collect();
    Ok((loss.host, loss.proposals, grads))
}

/// Everything the run needs, prepared once.
struct Setup<'a, D: Detector> {
    detector: &'a Frozen<D>,
    cfg: &'a Config,
    params: FieldParams,
    variant_kind: Variant,
    index: FieldIndex,
    bins: Bins,
    spec: AdvLossSpec,
    scenes: Vec<Scene>,
    /// Scenes with something to deform.
    active: Vec<usize>,
    val: &'a [LabelledFrame],
    val_scenes: Vec<Scene>,
    /// The detector's predictions on the clean validation frames (the ASR's reference), computed once.
    clean: Vec<Vec<vfield_detect::Detection>>,
    /// The per-epoch ASR's frames: the first this many of `val`.
    epoch_frames: usize,
    fingerprint: String,
    opts: &'a LearnOptions,
    adam: AdamConfig,
}

/// Learns this shard's variants of the bank `cfg` describes, against `detector` (frozen, on an autodiff device),
/// from `train`, measuring the ASR on `val` (which may be empty). `cfg_path` names the config in errors.
///
/// # Errors
/// [`LearnError`].
pub fn learn<D: Detector>(
    detector: &Frozen<D>,
    train: &[Sample],
    val: &[LabelledFrame],
    cfg: &Config,
    cfg_path: &Path,
    opts: &LearnOptions,
    observer: &mut dyn LearnObserver,
) -> Result<LearnOutput, LearnError> {
    let setup = Setup::new(detector, train, val, cfg, cfg_path, opts)?;
    let mut variants = Vec::new();
    let mut epochs_left = opts.stop_after_epochs;
    for n in opts.shard.variants(cfg.learn.variants) {
        variants.push(setup.variant(n, &mut epochs_left, observer)?);
    }
    let mut meta = BankMeta::new(setup.params, setup.bins.clone(), cfg.learn.variants, &cfg.learn.class);
    meta.min_points = cfg.learn.min_points;
    meta.variant_kind = setup.variant_kind.name().to_string();
    meta.detector = opts.detector.clone();
    meta.frames = train.len();
    meta.stats = variants.iter().map(|v| v.stats.clone()).collect();
    meta.learn_config = cfg.to_toml();
    Ok(LearnOutput { meta, variants, shard: opts.shard })
}

impl<'a, D: Detector> Setup<'a, D> {
    fn new(
        detector: &'a Frozen<D>,
        train: &[Sample],
        val: &'a [LabelledFrame],
        cfg: &'a Config,
        cfg_path: &Path,
        opts: &'a LearnOptions,
    ) -> Result<Self, LearnError> {
        let device = detector.device();
        if !device.is_autodiff() {
            return Err(LearnError::NotAutodiff { device: format!("{device:?}") });
        }
        let names = detector.class_names();
        let class = names
            .iter()
            .position(|n| n.eq_ignore_ascii_case(&cfg.learn.class))
            .ok_or_else(|| LearnError::NoClass { class: cfg.learn.class.clone(), names: names.clone() })?;
        let params = cfg.field_params(cfg_path)?;
        let variant_kind = cfg.variant(cfg_path)?;
        let index = FieldIndex::new(&params)?;
        let limit = LearnConfig::frames_within(cfg.learn.max_frames, train.len());
        let train = &train[..limit];
        let probe = cfg.bins(&[]);
        let values = grouping_values(train, &probe, class, cfg.learn.min_points, &opts.origin);
        let bins = cfg.bins(&values);
        let scenes = plan_scenes(train, &index, &params, &bins, class, cfg.learn.min_points, &opts.origin);
        let active: Vec<usize> = (0..scenes.len()).filter(|&i| !scenes[i].targets.is_empty()).collect();
        if active.is_empty() {
            return Err(LearnError::NoTargets { class: cfg.learn.class.clone(), min_points: cfg.learn.min_points });
        }
        let vlimit = LearnConfig::frames_within(cfg.learn.max_val_frames, val.len());
        let val = &val[..vlimit];
        let epoch_frames = LearnConfig::frames_within(cfg.learn.epoch_val_frames, val.len());
        let val_samples: Vec<Sample> = val.iter().map(|f| f.sample.clone()).collect();
        let val_scenes = plan_scenes(&val_samples, &index, &params, &bins, class, cfg.learn.min_points, &opts.origin);
        let clean = if val.is_empty() {
            Vec::new()
        } else {
            vfield_detect::run::evaluate::predict_frames(detector, val, cfg.learn.batch_size)?
        };
        let ids: Vec<&str> = train.iter().map(|s| s.id.as_str()).collect();
        let fingerprint = sha256_hex(
            format!("{}\n{}\n{}\n{}", cfg.to_toml(), opts.detector.weights_sha256, ids.join(","), val.len()).as_bytes(),
        );
        Ok(Self {
            detector,
            cfg,
            params,
            variant_kind,
            index,
            bins,
            spec: AdvLossSpec { min_score: cfg.learn.min_score, class },
            scenes,
            active,
            val,
            val_scenes,
            clean,
            epoch_frames,
            fingerprint,
            opts,
            adam: AdamConfig { lr: cfg.learn.lr, ..AdamConfig::default() },
        })
    }

    fn ckpt_path(&self, n: usize) -> PathBuf {
        self.opts.run_dir.join(format!("variant_{n:02}.ckpt"))
    }

    fn load_checkpoint(&self, n: usize) -> Result<Option<Checkpoint>, LearnError> {
        let path = self.ckpt_path(n);
        if !path.exists() {
            return Ok(None);
        }
        let err = |message: String| LearnError::Checkpoint { path: path.clone(), message };
        let bytes = std::fs::read(&path).map_err(|e| err(e.to_string()))?;
        let c: Checkpoint = bincode::deserialize(&bytes).map_err(|e| {
            err(format!(
                "unreadable checkpoint ({e}): truncated, or written by another version of vfield; use a new run \
                 directory"
            ))
        })?;
        if c.fingerprint != self.fingerprint || c.variant != n {
            return Err(err(
                "written by a run with another configuration, detector or training set; use a new run directory".into(),
            ));
        }
        Ok(Some(c))
    }

    fn save_checkpoint(&self, c: &Checkpoint) -> Result<(), LearnError> {
        let path = self.ckpt_path(c.variant);
        let err = |message: String| LearnError::Checkpoint { path: path.clone(), message };
        std::fs::create_dir_all(&self.opts.run_dir).map_err(|e| err(e.to_string()))?;
        let bytes = bincode::serialize(c).map_err(|e| err(e.to_string()))?;
        crashd_io::write_atomic(&path, &bytes).map_err(|e| err(e.to_string()))
    }

    /// Learns variant `n` (or resumes it), checkpointing every epoch.
    fn variant(
        &self,
        n: usize,
        epochs_left: &mut Option<usize>,
        observer: &mut dyn LearnObserver,
    ) -> Result<VariantResult, LearnError> {
        let seed = variant_seed(self.cfg.learn.seed, n);
        let g = self.bins.len();
        let learns = self.variant_kind.learns();
        let mut c = match self.load_checkpoint(n)? {
            Some(c) => c,
            None => {
                // No-learn: a random field of the full constraints, uniform in +-eps (Table 5).
                let amplitude = if learns { self.cfg.learn.init } else { self.params.eps };
                let fields = initial_fields(&self.index, g, amplitude, seed);
                Checkpoint {
                    fingerprint: self.fingerprint.clone(),
                    variant: n,
                    epochs_done: 0,
                    finished: false,
                    fields: fields.into_iter().map(|f| f.vectors).collect(),
                    adam: (0..g)
                        .map(|_| {
                            (vec![0.0; 3 * self.index.lattice().len()], vec![0.0; 3 * self.index.lattice().len()], 0)
                        })
                        .collect(),
                    history: Vec::new(),
                }
            }
        };
        let mut fields: Vec<VectorField> = c.fields.iter().map(|v| VectorField { vectors: v.clone() }).collect();
        let mut adam: Vec<AdamState> =
            c.adam.iter().map(|(m, v, s)| AdamState { m: m.clone(), v: v.clone(), steps: *s }).collect();
        let epochs = if learns { self.cfg.learn.epochs } else { 0 };
        while !c.finished && c.epochs_done < epochs {
            if epochs_left.is_some_and(|e| e == 0) {
                break;
            }
            let mut record = self.epoch(n, seed, c.epochs_done, &mut fields, &mut adam, observer)?;
            c.epochs_done += 1;
            c.finished = c.epochs_done >= epochs || self.converged(&c.history, record.l_adv);
            // The ASR after every `val_every` epochs, and after the last one, which the stopping rule may bring
            // forward: that one on all the validation frames too.
            let every = self.cfg.learn.val_every;
            if !self.val.is_empty() && (c.finished || (every > 0 && c.epochs_done.is_multiple_of(every))) {
                self.measure(&mut record, &fields, c.finished)?;
            }
            c.history.push(record.clone());
            c.fields = fields.iter().map(|f| f.vectors.clone()).collect();
            c.adam = adam.iter().map(|a| (a.m.clone(), a.v.clone(), a.steps)).collect();
            self.save_checkpoint(&c)?;
            observer.epoch(&record);
            if let Some(e) = epochs_left.as_mut() {
                *e -= 1;
            }
        }
        if !learns && !c.finished {
            let mut record = EpochRecord {
                variant: n,
                epoch: 0,
                l_adv: 0.0,
                objects: 0,
                proposals: 0,
                seconds: 0.0,
                asr: None,
                asr_frames: 0,
                final_asr: None,
            };
            if !self.val.is_empty() {
                self.measure(&mut record, &fields, true)?;
            }
            c.history.push(record);
            c.finished = true;
            self.save_checkpoint(&c)?;
        }
        let last = c.history.last();
        let stats = VariantStats {
            seed,
            epochs: c.epochs_done,
            final_l_adv: last.map_or(0.0, |r| r.l_adv),
            final_asr: c.history.iter().rev().find_map(|r| r.final_asr),
            detector: None,
        };
        Ok(VariantResult { variant: n, fields, history: c.history, stats })
    }

    /// Whether, with an epoch of loss `l_adv` after `history`, the last `patience` epochs fell by less than
    /// `min_delta` (relative) below the best before them.
    fn converged(&self, history: &[EpochRecord], l_adv: f64) -> bool {
        let p = self.cfg.learn.patience;
        if p == 0 || history.len() < p {
            return false;
        }
        let (before, recent) = history.split_at(history.len() + 1 - p);
        let best = before.iter().map(|r| r.l_adv).fold(f64::INFINITY, f64::min);
        recent.iter().map(|r| r.l_adv).chain([l_adv]).all(|l| l > best * (1.0 - self.cfg.learn.min_delta))
    }

    /// One epoch of variant `n`: steps over its shuffled frames.
    fn epoch(
        &self,
        n: usize,
        seed: u64,
        epoch: usize,
        fields: &mut [VectorField],
        adam: &mut [AdamState],
        observer: &mut dyn LearnObserver,
    ) -> Result<EpochRecord, LearnError> {
        let t0 = Instant::now();
        let mut order = self.active.clone();
        SplitMix64::new(seed ^ (epoch as u64 + 1).wrapping_mul(0xA24B_AED4_963E_E407)).shuffle(&mut order);
        let bs = self.cfg.learn.batch_size.max(1);
        let steps = order.len().div_ceil(bs);
        let (mut sum, mut objects, mut proposals) = (0.0f64, 0usize, 0usize);
        for (step, chunk) in order.chunks(bs).enumerate() {
            let scenes: Vec<&Scene> = chunk.iter().map(|&i| &self.scenes[i]).collect();
            let (loss, np) = field_step(self.detector, &scenes, fields, adam, &self.spec, &self.adam, self.params.eps)?;
            sum += loss;
            proposals += np;
            objects += scenes.iter().map(|s| s.targets.len()).sum::<usize>();
            observer.step(n, epoch, step + 1, steps);
        }
        Ok(EpochRecord {
            variant: n,
            epoch: epoch + 1,
            l_adv: sum / objects.max(1) as f64,
            objects,
            proposals,
            seconds: t0.elapsed().as_secs_f64(),
            asr: None,
            asr_frames: 0,
            final_asr: None,
        })
    }

    /// Writes into `record` the ASR of `fields` (every eligible object deformed by its group's field) on the
    /// per-epoch frames and, when `all`, on all the validation frames, from one pass over the frames it needs.
    fn measure(&self, record: &mut EpochRecord, fields: &[VectorField], all: bool) -> Result<(), LearnError> {
        let l = &self.cfg.learn;
        let (e, m) = (self.epoch_frames, if all { self.val.len() } else { self.epoch_frames });
        let deformed = deformed_frames(&self.val[..m], &self.val_scenes[..m], fields)?;
        let dets = vfield_detect::run::evaluate::predict_frames(self.detector, &deformed, l.batch_size)?;
        let asr = |k: usize| -> Result<f64, LearnError> {
            Ok(asr_between(self.detector, &self.val[..k], &self.clean[..k], &dets[..k], &l.class)?.asr_percent)
        };
        let sub = asr(e)?;
        record.asr = Some(sub);
        record.asr_frames = e;
        record.final_asr = if !all {
            None
        } else if e == m {
            Some(sub)
        } else {
            Some(asr(m)?)
        };
        Ok(())
    }
}
