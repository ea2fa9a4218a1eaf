//! The baselines as training augmentation: every training frame's adversarial example computed once against a
//! frozen detector and cached on disk ([`prepare`]), then swapped in for one object per scene (or a share) by a
//! pipeline step ([`CachedAdversarial`], the config's `adversarial` step). The cache folder's name holds a key of
//! everything the examples depend on (method, budget, class, the sha256 of the detector's weights), so other
//! weights or another budget never reuse a stale example; each file also records the frame's point count and a
//! checksum of its points, so a changed dataset is recomputed rather than misapplied.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};
use vfield_bank::ObjectPolicy;
use vfield_detect::augment::{AugmentError, SceneAugment, object_policy};
use vfield_detect::{Detector, Frozen, Sample};
use vfield_geom::rng::SplitMix64;

use crate::baselines::{AttackedFrame, AttackedObject, BaselineError, Budget, Method, attack_samples, replace_objects};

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
        use sha2::Digest;
        let json = serde_json::to_string(self).unwrap_or_default();
        sha2::Sha256::digest(json.as_bytes()).iter().take(8).map(|b| format!("{b:02x}")).collect()
    }

    /// The folder of this spec's examples under `root`.
    #[must_use]
    pub fn folder(&self, root: &Path) -> PathBuf {
        root.join(format!("{}-{}", self.method.name(), self.key()))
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

fn cache_err(path: &Path, message: impl std::fmt::Display) -> BaselineError {
    BaselineError::Cache { path: path.to_path_buf(), message: message.to_string() }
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
}

/// Makes sure every one of `samples` has its adversarial example in the cache under `root`: reuses what fits,
/// attacks the rest (`spec.budget.batch_size` frames at a time, each batch written before the next starts, so a
/// killed run loses one batch at most). `on_batch(done, pending)` after each batch.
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
) -> Result<PrepareReport, BaselineError> {
    let folder = spec.folder(root);
    std::fs::create_dir_all(&folder).map_err(|e| cache_err(&folder, e))?;
    let spec_path = folder.join("spec.json");
    let json = serde_json::to_string_pretty(spec).map_err(|e| cache_err(&spec_path, e))?;
    crashd_io::write_atomic(&spec_path, json.as_bytes()).map_err(|e| cache_err(&spec_path, e))?;
    let pending: Vec<&Sample> = samples.iter().copied().filter(|s| read_entry(&folder, s).is_none()).collect();
    let reused = samples.len() - pending.len();
    let start = Instant::now();
    let mut objects = 0;
    let mut done = 0;
    for chunk in pending.chunks(spec.budget.batch_size.max(1)) {
        let frames = attack_samples(detector, chunk, class, spec.method, &spec.budget, &mut |_, _| {})?;
        for (s, f) in chunk.iter().zip(frames) {
            objects += f.objects.len();
            let path = folder.join(file_name(&s.id));
            let entry = Entry { n_points: s.points.len(), checksum: checksum(&s.points), frame: f };
            let bytes = bincode::serialize(&entry).map_err(|e| cache_err(&path, e))?;
            crashd_io::write_atomic(&path, &bytes).map_err(|e| cache_err(&path, e))?;
        }
        done += chunk.len();
        on_batch(done, pending.len());
    }
    Ok(PrepareReport { folder, computed: pending.len(), reused, objects, seconds: start.elapsed().as_secs_f64() })
}

/// The cached adversarial examples of a training set as a pipeline step (`adversarial:<method>`): it swaps one
/// attacked object of the scene (or each with the step's fraction) for its adversarial points.
#[derive(Debug)]
pub struct CachedAdversarial {
    name: String,
    entries: HashMap<String, Entry>,
    policy: ObjectPolicy,
}

impl CachedAdversarial {
    /// Loads the examples of every one of `samples` from the cache under `root` ([`prepare`] must have run).
    ///
    /// # Errors
    /// [`BaselineError::Cache`] for a frame without a fitting example, or a fraction outside `[0, 1]`.
    pub fn open(
        root: &Path,
        spec: &CacheSpec,
        samples: &[&Sample],
        fraction: Option<f64>,
    ) -> Result<Self, BaselineError> {
        let folder = spec.folder(root);
        let name = format!("adversarial:{}", spec.method.name());
        let policy = object_policy(&name, fraction).map_err(|e| cache_err(&folder, e))?;
        let mut entries = HashMap::with_capacity(samples.len());
        for s in samples {
            let Some(e) = read_entry(&folder, s) else {
                return Err(cache_err(
                    &folder.join(file_name(&s.id)),
                    format!("no adversarial example of frame {} fits it: prepare the cache first", s.id),
                ));
            };
            entries.insert(s.id.clone(), e);
        }
        Ok(Self { name, entries, policy })
    }

    /// The example of a frame.
    #[must_use]
    pub fn frame(&self, id: &str) -> Option<&AttackedFrame> {
        self.entries.get(id).map(|e| &e.frame)
    }
}

impl SceneAugment for CachedAdversarial {
    fn name(&self) -> &str {
        &self.name
    }

    fn apply(&self, sample: &mut Sample, rng: &mut SplitMix64) -> Result<(), AugmentError> {
        let fail =
            |message: String| AugmentError::Failed { step: self.name.clone(), frame: sample.id.clone(), message };
        let Some(e) = self.entries.get(&sample.id) else {
            return Err(fail("the frame has no cached adversarial example".into()));
        };
        if e.n_points != sample.points.len() || e.checksum != checksum(&sample.points) {
            return Err(fail(format!(
                "the frame is not the one its example was computed on ({} points, the example's frame {}): the \
                 step must come first in the pipeline",
                sample.points.len(),
                e.n_points
            )));
        }
        let objects = &e.frame.objects;
        let chosen: Vec<&AttackedObject> = match self.policy {
            ObjectPolicy::One if objects.is_empty() => Vec::new(),
            ObjectPolicy::One => vec![&objects[rng.below(objects.len())]],
            ObjectPolicy::Fraction(f) => objects.iter().filter(|_| rng.next_f64() < f).collect(),
            ObjectPolicy::All => objects.iter().collect(),
        };
        if !chosen.is_empty() {
            sample.points = replace_objects(&sample.points, &chosen);
        }
        Ok(())
    }
}

/// Frames attacked at `root` by `spec`, read back (for `vfield attack`, which reuses a cache the same way).
///
/// # Errors
/// [`BaselineError::Cache`] for a frame without a fitting example.
pub fn read_frames(root: &Path, spec: &CacheSpec, samples: &[&Sample]) -> Result<Vec<AttackedFrame>, BaselineError> {
    let c = CachedAdversarial::open(root, spec, samples, None)?;
    Ok(samples.iter().filter_map(|s| c.frame(&s.id).cloned()).collect())
}
