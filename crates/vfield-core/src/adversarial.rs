//! The baselines as training augmentation: every training frame's adversarial example computed once against a
//! frozen detector and cached on disk ([`prepare`]), then swapped in for one object per scene (or a share) by a
//! pipeline step ([`CachedAdversarial`], the config's `adversarial` step). The cache folder's name holds a key of
//! everything the examples depend on (method, budget, class, the sha256 of the detector's weights), so other
//! weights or another budget never reuse a stale example; each file also records the frame's point count and a
//! checksum of its points, so a changed dataset is recomputed rather than misapplied.
//!
//! Beside the examples, the same root keeps the [`L2Stage`] of every batch that L2, removal or generation
//! attacked (`l2-stage-KEY/`, one file per batch, named by its frames and position and checked against them):
//! the three attacks share that first optimisation, so whichever prepares a batch second or third starts from it.
//! Its [`PrepareReport`] counts the seconds the reused stages took when they were computed, so the time an attack
//! reports stays what its examples cost.

use std::cell::Cell;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};
use vfield_bank::ObjectPolicy;
use vfield_detect::augment::{AugmentError, SceneAugment, object_policy};
use vfield_detect::{Detector, Frozen, Sample};
use vfield_geom::rng::SplitMix64;

use crate::baselines::{
    AttackedFrame, AttackedObject, BaselineError, Budget, L2Stage, Method, StageStore, attack_samples_with,
    replace_objects,
};

/// What a cache of adversarial examples depends on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CacheSpec {
    /// The attack.
    pub method: Method,
    /// Its budget.
    pub budget: Budget,
    /// The attacked class's name.
    pub class: String,
    /// sha256 of the detector's weight file.
    pub detector_sha256: String,
}

impl CacheSpec {
    /// 16 hex digits of the sha256 of the spec's JSON.
    #[must_use]
    pub fn key(&self) -> String {
        let json = serde_json::to_string(self).unwrap_or_default();
        let mut hex = crate::learn::sha256_hex(json.as_bytes());
        hex.truncate(16);
        hex
    }

    /// The folder of this spec's examples under `root`.
    #[must_use]
    pub fn folder(&self, root: &Path) -> PathBuf {
        root.join(format!("{}-{}", self.method.name(), self.key()))
    }

    /// The folder of the [`L2Stage`]s under `root` that this spec's attack shares with the other two that begin
    /// with it (the same budget, class and detector), if it is one of them.
    #[must_use]
    pub fn stage_folder(&self, root: &Path) -> Option<PathBuf> {
        let l2 = Self { method: Method::L2, ..self.clone() };
        self.method.uses_l2_stage().then(|| root.join(format!("l2-stage-{}", l2.key())))
    }
}

/// One kept stage: what it was computed on, and the stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct StageEntry {
    first_index: usize,
    /// Per frame of the batch: id, point count, checksum.
    frames: Vec<(String, usize, u64)>,
    stage: L2Stage,
}

/// The [`StageStore`] of a cache folder, counting what it hands back.
struct StageCache {
    folder: PathBuf,
    reused: Cell<usize>,
    reused_seconds: Cell<f64>,
}

impl StageCache {
    fn new(folder: PathBuf) -> Self {
        Self { folder, reused: Cell::new(0), reused_seconds: Cell::new(0.0) }
    }

    fn describe(batch: &[&Sample], first_index: usize) -> (Vec<(String, usize, u64)>, PathBuf) {
        let frames: Vec<(String, usize, u64)> =
            batch.iter().map(|s| (s.id.clone(), s.points.len(), checksum(&s.points))).collect();
        let json = serde_json::to_string(&(first_index, &frames)).unwrap_or_default();
        let mut hex = crate::learn::sha256_hex(json.as_bytes());
        hex.truncate(16);
        (frames, PathBuf::from(format!("{hex}.bin")))
    }
}

impl StageStore for StageCache {
    fn get(&self, batch: &[&Sample], first_index: usize) -> Option<L2Stage> {
        let (frames, name) = Self::describe(batch, first_index);
        let bytes = std::fs::read(self.folder.join(name)).ok()?;
        let e: StageEntry = bincode::deserialize(&bytes).ok()?;
        (e.first_index == first_index && e.frames == frames).then(|| {
            self.reused.set(self.reused.get() + 1);
            self.reused_seconds.set(self.reused_seconds.get() + e.stage.seconds);
            e.stage
        })
    }

    fn put(&self, batch: &[&Sample], first_index: usize, stage: &L2Stage) -> Result<(), BaselineError> {
        let (frames, name) = Self::describe(batch, first_index);
        let path = self.folder.join(name);
        std::fs::create_dir_all(&self.folder).map_err(|e| cache_err(&self.folder, e))?;
        let entry = StageEntry { first_index, frames, stage: stage.clone() };
        let bytes = bincode::serialize(&entry).map_err(|e| cache_err(&path, e))?;
        crashd_io::write_atomic(&path, &bytes).map_err(|e| cache_err(&path, e))
    }
}

/// One cached frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Entry {
    n_points: usize,
    checksum: u64,
    frame: AttackedFrame,
}

/// FNV-1a over the points' bit patterns: cheap enough to check on every use.
fn checksum(points: &[[f32; 4]]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for v in points.iter().flatten() {
        for b in v.to_bits().to_le_bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    }
    h
}

fn file_name(id: &str) -> String {
    let safe: String =
        id.chars().map(|c| if c.is_ascii_alphanumeric() || "-_.".contains(c) { c } else { '_' }).collect();
    format!("{safe}.bin")
}

/// What can go wrong with a cache of adversarial examples (the file or folder is named by
/// [`BaselineError::Cache`]).
#[derive(Debug, thiserror::Error)]
pub enum CacheError {
    /// The folder could not be made.
    #[error(transparent)]
    Os(#[from] std::io::Error),
    /// A file could not be written.
    #[error(transparent)]
    Write(#[from] crashd_io::IoError),
    /// An example could not be encoded.
    #[error("encoding an example: {0}")]
    Encode(#[from] bincode::Error),
    /// The spec could not be written as JSON.
    #[error("the cache's spec: {0}")]
    Spec(#[from] serde_json::Error),
    /// A frame has no example that fits it.
    #[error("no adversarial example of frame {frame} fits it: prepare the cache first")]
    Missing {
        /// The frame id.
        frame: String,
    },
}

fn cache_err(path: &Path, source: impl Into<CacheError>) -> BaselineError {
    BaselineError::Cache { path: path.to_path_buf(), source: source.into() }
}

/// Reads the cached entry of `sample` when it is there and still fits the frame.
fn read_entry(folder: &Path, sample: &Sample) -> Option<Entry> {
    let bytes = std::fs::read(folder.join(file_name(&sample.id))).ok()?;
    let e: Entry = bincode::deserialize(&bytes).ok()?;
    (e.frame.id == sample.id && e.n_points == sample.points.len() && e.checksum == checksum(&sample.points))
        .then_some(e)
}

/// What [`prepare`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct PrepareReport {
    /// The cache folder.
    pub folder: PathBuf,
    /// Frames attacked now.
    pub computed: usize,
    /// Frames whose cached example was reused.
    pub reused: usize,
    /// Objects attacked now.
    pub objects: usize,
    /// Seconds spent attacking.
    pub seconds: f64,
    /// Batches whose [`L2Stage`] was reused (computed by another of L2, removal and generation).
    pub stages_reused: usize,
    /// The seconds those stages took when they were computed: `seconds + stage_seconds` is what the examples
    /// computed now cost.
    pub stage_seconds: f64,
}

/// The examples of a set of frames, each read or computed once: what [`prepare`] returns and
/// [`CachedAdversarial::open`] loads.
#[derive(Debug)]
pub struct Examples {
    method: Method,
    entries: HashMap<String, Entry>,
}

impl Examples {
    /// The example of a frame.
    #[must_use]
    pub fn frame(&self, id: &str) -> Option<&AttackedFrame> {
        self.entries.get(id).map(|e| &e.frame)
    }

    /// The pipeline step that swaps these examples in: one object per scene, or each with `fraction`.
    ///
    /// # Errors
    /// [`BaselineError::Augment`] for a fraction outside `[0, 1]`.
    pub fn into_step(self, fraction: Option<f64>) -> Result<CachedAdversarial, BaselineError> {
        let name = format!("adversarial:{}", self.method.name());
        let policy = object_policy(&name, fraction)?;
        Ok(CachedAdversarial { name, examples: self, policy })
    }
}

/// Makes sure every one of `samples` has its adversarial example in the cache under `root`: reuses what fits,
/// attacks the rest (`spec.budget.batch_size` frames at a time, each batch written before the next starts, so a
/// killed run loses one batch at most), sharing each batch's [`L2Stage`] through `root` with the other attacks
/// that begin with it. `on_batch(done, pending)` after each batch. Returns what it did and
/// every frame's example, so that nothing is read twice.
///
/// # Errors
/// [`BaselineError`]: the detector, a budget that cannot work, or a cache file that cannot be written.
pub fn prepare<D: Detector>(
    detector: &Frozen<D>,
    samples: &[&Sample],
    class: usize,
    spec: &CacheSpec,
    root: &Path,
    on_batch: &mut dyn FnMut(usize, usize),
) -> Result<(PrepareReport, Examples), BaselineError> {
    let folder = spec.folder(root);
    std::fs::create_dir_all(&folder).map_err(|e| cache_err(&folder, e))?;
    let spec_path = folder.join("spec.json");
    let json = serde_json::to_string_pretty(spec).map_err(|e| cache_err(&spec_path, e))?;
    crashd_io::write_atomic(&spec_path, json.as_bytes()).map_err(|e| cache_err(&spec_path, e))?;
    let mut entries = HashMap::with_capacity(samples.len());
    let mut pending: Vec<&Sample> = Vec::new();
    for s in samples {
        match read_entry(&folder, s) {
            Some(e) => {
                entries.insert(s.id.clone(), e);
            }
            None => pending.push(s),
        }
    }
    let reused = entries.len();
    let start = Instant::now();
    let mut objects = 0;
    let mut done = 0;
    let stages = spec.stage_folder(root).map(StageCache::new);
    let store = stages.as_ref().map(|s| s as &dyn StageStore);
    for chunk in pending.chunks(spec.budget.batch_size.max(1)) {
        let frames = attack_samples_with(detector, chunk, class, spec.method, &spec.budget, store, &mut |_, _| {})?;
        for (s, f) in chunk.iter().zip(frames) {
            objects += f.objects.len();
            let path = folder.join(file_name(&s.id));
            let entry = Entry { n_points: s.points.len(), checksum: checksum(&s.points), frame: f };
            let bytes = bincode::serialize(&entry).map_err(|e| cache_err(&path, e))?;
            crashd_io::write_atomic(&path, &bytes).map_err(|e| cache_err(&path, e))?;
            entries.insert(s.id.clone(), entry);
        }
        done += chunk.len();
        on_batch(done, pending.len());
    }
    let report = PrepareReport {
        folder,
        computed: pending.len(),
        reused,
        objects,
        seconds: start.elapsed().as_secs_f64(),
        stages_reused: stages.as_ref().map_or(0, |s| s.reused.get()),
        stage_seconds: stages.as_ref().map_or(0.0, |s| s.reused_seconds.get()),
    };
    Ok((report, Examples { method: spec.method, entries }))
}

/// Why [`CachedAdversarial`] cannot swap a frame's objects.
#[derive(Debug, thiserror::Error)]
pub enum StepError {
    /// The cache has no example of the frame.
    #[error("the frame has no cached adversarial example")]
    NotCached,
    /// The frame is not the one its example was computed on.
    #[error(
        "the frame is not the one its example was computed on ({points} points, the example's frame {expected}): \
         the step must come first in the pipeline"
    )]
    Altered {
        /// The frame's points now.
        points: usize,
        /// The example's frame's.
        expected: usize,
    },
}

/// The cached adversarial examples of a training set as a pipeline step (`adversarial:<method>`): it swaps one
/// attacked object of the scene (or each with the step's fraction) for its adversarial points.
#[derive(Debug)]
pub struct CachedAdversarial {
    name: String,
    examples: Examples,
    policy: ObjectPolicy,
}

impl CachedAdversarial {
    /// Loads the examples of every one of `samples` from the cache under `root` ([`prepare`] must have run), as
    /// the step.
    ///
    /// # Errors
    /// [`BaselineError::Cache`] for a frame without a fitting example, [`BaselineError::Augment`] for a fraction
    /// outside `[0, 1]`.
    pub fn open(
        root: &Path,
        spec: &CacheSpec,
        samples: &[&Sample],
        fraction: Option<f64>,
    ) -> Result<Self, BaselineError> {
        let folder = spec.folder(root);
        let mut entries = HashMap::with_capacity(samples.len());
        for s in samples {
            let Some(e) = read_entry(&folder, s) else {
                return Err(cache_err(&folder.join(file_name(&s.id)), CacheError::Missing { frame: s.id.clone() }));
            };
            entries.insert(s.id.clone(), e);
        }
        Examples { method: spec.method, entries }.into_step(fraction)
    }

    /// The example of a frame.
    #[must_use]
    pub fn frame(&self, id: &str) -> Option<&AttackedFrame> {
        self.examples.frame(id)
    }
}

impl SceneAugment for CachedAdversarial {
    fn name(&self) -> &str {
        &self.name
    }

    fn apply(&self, sample: &mut Sample, rng: &mut SplitMix64) -> Result<(), AugmentError> {
        let fail =
            |e: StepError| AugmentError::Failed { step: self.name.clone(), frame: sample.id.clone(), source: e.into() };
        let Some(e) = self.examples.entries.get(&sample.id) else {
            return Err(fail(StepError::NotCached));
        };
        if e.n_points != sample.points.len() || e.checksum != checksum(&sample.points) {
            return Err(fail(StepError::Altered { points: sample.points.len(), expected: e.n_points }));
        }
        let objects = &e.frame.objects;
        let chosen: Vec<&AttackedObject> =
            self.policy.choose((0..objects.len()).collect(), rng).into_iter().map(|i| &objects[i]).collect();
        if !chosen.is_empty() {
            sample.points = replace_objects(&sample.points, &chosen);
        }
        Ok(())
    }
}
