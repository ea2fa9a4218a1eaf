//! The sample-specific baselines of Table 1, as the paper's supplementary describes them, all through the same
//! adversarial loss as the fields (`L_adv`, [`crate::loss`]) against a frozen detector:
//!
//! - **iterative gradient L2** (Xiang et al. 2019): a displacement `m` per point of every attacked object, Adam,
//!   each `|m|_2 <= eps` (the supplementary's constraint; Xiang et al. penalise `lambda |m|_2` and search lambda
//!   by bisection, 10 x 500 iterations: far beyond our budget, see docs/METHOD.md);
//! - **Chamfer** (Liu et al. 2020): the same on `L_adv + lambda C(p + m, p)`, lambda 0.1, with the object's
//!   Chamfer distance held below eps (rescaling its displacements when a step leaves that ball);
//! - **removal** (Yang et al.): the share (10 %) of an object's points that moved most under the L2 attack (its
//!   critical points) removed;
//! - **generation** (Xiang et al.): that many copies of the critical points added, then the L2 attack on the added
//!   points alone, kept inside the object's box.
//!
//! L2, removal and generation begin with the same optimisation (the L2 one, same seed, batch and budget): an
//! [`L2Stage`]. Given a [`StageStore`] ([`attack_samples_with`]; [`crate::adversarial::prepare`] keeps one beside
//! its examples), the first of the three to attack a batch keeps its stage and the others start from it, with
//! byte-identical results.
//!
//! The result of a frame is an [`AttackedFrame`]: each attacked object's original point indices and the points
//! that replace them, so that a training step can swap one object of a frame for its adversarial version
//! ([`replace_objects`]) and the cache can store it ([`crate::adversarial`]).

use burn::prelude::*;
use serde::{Deserialize, Serialize};
use vfield_detect::{DetectError, Detector, Frozen, PointBatch, Sample};
use vfield_geom::rng::SplitMix64;
use vfield_geom::{Box3, ChamferTo, VectorField};

use crate::adam::{AdamConfig, AdamState};
use crate::loss::{AdvLossSpec, adversarial_loss};

/// A baseline attack.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// Iterative gradient L2.
    L2,
    /// Chamfer attack.
    Chamfer,
    /// Adversarial point generation.
    Generation,
    /// Adversarial point removal.
    Removal,
}

impl Method {
    /// Every method, in the order of Table 1.
    pub const ALL: [Self; 4] = [Self::L2, Self::Chamfer, Self::Generation, Self::Removal];

    /// The name configs and the command line use.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::L2 => "l2",
            Self::Chamfer => "chamfer",
            Self::Generation => "generation",
            Self::Removal => "removal",
        }
    }

    /// The method of a name.
    ///
    /// # Errors
    /// [`BaselineError::UnknownMethod`].
    pub fn from_name(name: &str) -> Result<Self, BaselineError> {
        Self::ALL
            .into_iter()
            .find(|m| m.name() == name)
            .ok_or_else(|| BaselineError::UnknownMethod { name: name.to_string() })
    }

    /// Whether the attack begins with the [`L2Stage`] (L2, removal, generation; not Chamfer, whose
    /// optimisation has its own bound and penalty).
    #[must_use]
    pub fn uses_l2_stage(self) -> bool {
        matches!(self, Self::L2 | Self::Removal | Self::Generation)
    }
}

/// The first optimisation of a batch under the per-point L2 bound: what L2, removal and generation share.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct L2Stage {
    /// `L_adv` of the batch before the first step.
    pub loss_clean: f64,
    /// The displacements, per attacked object (the batch's frames in order, each frame's eligible objects in
    /// order), one per point.
    pub displacements: Vec<Vec<[f32; 3]>>,
    /// Optimisation steps taken.
    pub steps: usize,
    /// The generator's state after the stage (generation's second optimisation draws on from it).
    pub rng_state: u64,
    /// Seconds the stage took when it was computed: an attack that reuses it counts them in its cost.
    pub seconds: f64,
}

/// Where the [`L2Stage`]s of batches are kept.
pub trait StageStore {
    /// The kept stage of `batch`, attacked with `first_index` as the position of its first frame (the seed
    /// depends on it), if any still fits the batch's frames.
    fn get(&self, batch: &[&Sample], first_index: usize) -> Option<L2Stage>;

    /// Keeps the stage of `batch`.
    ///
    /// # Errors
    /// [`BaselineError::Cache`] when it cannot be written.
    fn put(&self, batch: &[&Sample], first_index: usize, stage: &L2Stage) -> Result<(), BaselineError>;
}

/// The budget of the attacks (the same for every frame; the cache key includes it).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Budget {
    /// Adam iterations of the L2 / Chamfer optimisation (and of the added points' for generation). An
    /// optimisation stops early once no proposal above the loss's score threshold is left near the objects.
    pub iterations: usize,
    /// Adam's learning rate, metres.
    pub lr: f64,
    /// The bound: `|m|_2` per point (L2, generation), the object's Chamfer distance (Chamfer); metres.
    pub eps: f64,
    /// Weight of the Chamfer term.
    pub chamfer_lambda: f64,
    /// Share of an object's points removed (removal) or added (generation).
    pub share: f64,
    /// Standard deviation of the initial displacements, metres (Xiang et al.: N(0, 0.01)).
    pub init_std: f64,
    /// Objects of the class with fewer points are not attacked.
    pub min_points: usize,
    /// Proposals scoring at least this take part in `L_adv` (the paper: 0.1).
    pub min_score: f32,
    /// Frames per forward pass.
    pub batch_size: usize,
    /// Seed of the initial displacements, mixed with the position of the batch's first frame in the list given to
    /// [`attack_samples`] (`adversarial::prepare` gives one batch at a time, so position 0: docs/METHOD.md).
    pub seed: u64,
}

impl Default for Budget {
    fn default() -> Self {
        Self {
            iterations: 40,
            lr: 0.01,
            eps: 0.3,
            chamfer_lambda: 0.1,
            share: 0.1,
            init_std: 0.01,
            min_points: 5,
            min_score: 0.1,
            batch_size: 4,
            seed: 0,
        }
    }
}

/// Errors of the baselines.
#[derive(Debug, thiserror::Error)]
pub enum BaselineError {
    /// The detector.
    #[error(transparent)]
    Detect(#[from] DetectError),
    /// The detector has no autodiff device.
    #[error("the detector lives on {device}, which has no autodiff: load it on `device.autodiff()`")]
    NotAutodiff {
        /// Its device.
        device: String,
    },
    /// A method name.
    #[error("unknown attack `{name}` (use l2, chamfer, generation, removal)")]
    UnknownMethod {
        /// The name given.
        name: String,
    },
    /// A budget that cannot work (which bound it breaks).
    #[error("attack budget: {0}")]
    Budget(&'static str),
    /// A cache file or folder of adversarial examples.
    #[error("{path}: {source}")]
    Cache {
        /// The file or folder.
        path: std::path::PathBuf,
        /// What went wrong there.
        source: crate::adversarial::CacheError,
    },
    /// The step's configuration (a fraction outside `[0, 1]`).
    #[error(transparent)]
    Augment(#[from] vfield_detect::augment::AugmentError),
}

/// One attacked object: the indices of its points in the clean frame and the points that replace them (as many
/// for L2 and Chamfer, fewer for removal, more for generation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AttackedObject {
    /// Its index among the frame's boxes.
    pub object: usize,
    /// The indices of its points in the clean frame.
    pub indices: Vec<u32>,
    /// The points that replace them.
    pub points: Vec<[f32; 4]>,
}

/// A frame's adversarial example.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AttackedFrame {
    /// The frame id.
    pub id: String,
    /// Every attacked object.
    pub objects: Vec<AttackedObject>,
    /// `L_adv` of the batch the frame was attacked in, before the first step.
    pub batch_loss_clean: f64,
    /// And after the last.
    pub batch_loss_attacked: f64,
    /// Optimisation steps taken.
    pub steps: usize,
}

impl AttackedFrame {
    /// The frame's points with every attacked object replaced.
    #[must_use]
    pub fn apply_all(&self, clean: &[[f32; 4]]) -> Vec<[f32; 4]> {
        replace_objects(clean, &self.objects.iter().collect::<Vec<_>>())
    }
}

/// `points` with each of `objects` replaced by its adversarial points: in place when the count is unchanged
/// (the point order stays), else its points removed and the new ones appended.
#[must_use]
pub fn replace_objects(points: &[[f32; 4]], objects: &[&AttackedObject]) -> Vec<[f32; 4]> {
    let mut out = points.to_vec();
    let mut drop = vec![false; points.len()];
    let mut appended = Vec::new();
    for o in objects {
        if o.indices.len() == o.points.len() {
            for (&i, p) in o.indices.iter().zip(&o.points) {
                if let Some(q) = out.get_mut(i as usize) {
                    *q = *p;
                }
            }
        } else {
            for &i in &o.indices {
                if let Some(d) = drop.get_mut(i as usize) {
                    *d = true;
                }
            }
            appended.extend_from_slice(&o.points);
        }
    }
    if appended.is_empty() && !drop.contains(&true) {
        return out;
    }
    let mut kept: Vec<[f32; 4]> = out.into_iter().zip(&drop).filter(|(_, d)| !**d).map(|(p, _)| p).collect();
    kept.extend(appended);
    kept
}

/// What one optimisation moves: per frame, groups of point indices (one per object) with their box and, for
/// the Chamfer attack, the clean object to stay close to.
struct Group {
    frame: usize,
    /// The object's index among the frame's boxes.
    object: usize,
    box3: Box3,
    indices: Vec<u32>,
    chamfer: Option<ChamferTo>,
    /// Keep the moved points inside the box (generation).
    clip: bool,
}

impl Group {
    /// The group's object with `points` in place of its own.
    fn attacked(&self, points: Vec<[f32; 4]>) -> AttackedObject {
        AttackedObject { object: self.object, indices: self.indices.clone(), points }
    }
}

enum Bound {
    /// `|m|_2 <= eps` per point.
    PerPoint(f64),
    /// `C(p + m, p) <= eps` per object, with the penalty `lambda C`.
    Chamfer { eps: f64, lambda: f64 },
}

/// One `[f32; 3]` per point of each group.
type Displacements = Vec<Vec<[f32; 3]>>;

fn xyz(p: &[f32; 4]) -> [f32; 3] {
    [p[0], p[1], p[2]]
}

/// Adam on the displacements of the groups' points against `L_adv`; returns them (one `[f32; 3]` per point of
/// each group, in group order) and the steps taken.
#[allow(clippy::too_many_arguments)]
fn optimise<D: Detector>(
    detector: &Frozen<D>,
    frames: &[Vec<[f32; 4]>],
    targets: &[Vec<Box3>],
    groups: &[Group],
    bound: &Bound,
    budget: &Budget,
    spec: &AdvLossSpec,
    rng: &mut SplitMix64,
) -> Result<(Displacements, usize), BaselineError> {
    let device = detector.device();
    let sizes: Vec<usize> = groups.iter().map(|g| g.indices.len()).collect();
    let total: usize = sizes.iter().sum();
    let mut m = VectorField {
        vectors: (0..total)
            .map(|_| std::array::from_fn(|_| (rng.normal() * budget.init_std) as f32))
            .collect::<Vec<[f32; 3]>>(),
    };
    let mut adam = AdamState::new(total);
    let cfg = AdamConfig { lr: budget.lr, ..AdamConfig::default() };
    let mut offsets = Vec::with_capacity(frames.len());
    let mut acc = 0;
    for f in frames {
        offsets.push(acc);
        acc += f.len();
    }
    let n = acc;
    project(&mut m, frames, groups, &sizes, bound);
    let mut steps = 0;
    for _ in 0..budget.iterations {
        let mut flat = vec![0.0f32; 3 * n];
        let mut s = 0;
        for g in groups {
            for &i in &g.indices {
                let o = 3 * (offsets[g.frame] + i as usize);
                flat[o..o + 3].copy_from_slice(&m.vectors[s]);
                s += 1;
            }
        }
        let disp = Tensor::<2>::from_data(TensorData::new(flat, [n, 3]), &device).require_grad();
        let proposals = detector.forward(&PointBatch::new(frames), Some(disp.clone()))?;
        let loss = adversarial_loss(detector, &proposals, targets, spec)?;
        if loss.proposals == 0 {
            break;
        }
        let Some(grad) = disp.grad(&loss.value.backward()) else {
            return Err(BaselineError::NotAutodiff { device: format!("{device:?}") });
        };
        let grad = DetectError::read("displacement gradient", grad.reshape([1, n, 3]))?;
        let mut g_host = vec![0.0f64; 3 * total];
        let mut s = 0;
        for (gi, g) in groups.iter().enumerate() {
            let start = s;
            for &i in &g.indices {
                let o = 3 * (offsets[g.frame] + i as usize);
                for k in 0..3 {
                    g_host[3 * s + k] = f64::from(grad[o + k]);
                }
                s += 1;
            }
            if let (Some(target), Bound::Chamfer { lambda, .. }) = (&g.chamfer, bound) {
                let x: Vec<[f32; 3]> = moved(&frames[g.frame], &g.indices, &m.vectors[start..start + sizes[gi]]);
                let (_, cg) = target.value_and_grad(&x);
                for (j, d) in cg.iter().enumerate() {
                    for k in 0..3 {
                        g_host[3 * (start + j) + k] += lambda * d[k];
                    }
                }
            }
        }
        adam.step(&cfg, &mut m, &g_host, f64::INFINITY);
        project(&mut m, frames, groups, &sizes, bound);
        steps += 1;
    }
    let mut out = Vec::with_capacity(groups.len());
    let mut s = 0;
    for len in sizes {
        out.push(m.vectors[s..s + len].to_vec());
        s += len;
    }
    Ok((out, steps))
}

/// The points `indices` of `frame` moved by `m` (intensity kept).
fn shifted(frame: &[[f32; 4]], indices: &[u32], m: &[[f32; 3]]) -> Vec<[f32; 4]> {
    indices
        .iter()
        .zip(m)
        .map(|(&i, d)| {
            let p = frame[i as usize];
            [p[0] + d[0], p[1] + d[1], p[2] + d[2], p[3]]
        })
        .collect()
}

/// Their coordinates alone (what the Chamfer distance compares).
fn moved(frame: &[[f32; 4]], indices: &[u32], m: &[[f32; 3]]) -> Vec<[f32; 3]> {
    shifted(frame, indices, m).iter().map(xyz).collect()
}

/// The bound after a step (and the box for generation's added points).
fn project(m: &mut VectorField, frames: &[Vec<[f32; 4]>], groups: &[Group], sizes: &[usize], bound: &Bound) {
    let mut s = 0;
    for (g, &len) in groups.iter().zip(sizes) {
        let part = &mut m.vectors[s..s + len];
        match bound {
            Bound::PerPoint(eps) => {
                for d in part.iter_mut() {
                    let norm = d.iter().map(|v| f64::from(*v).powi(2)).sum::<f64>().sqrt();
                    if norm > *eps {
                        let k = (eps / norm) as f32;
                        d.iter_mut().for_each(|v| *v *= k);
                    }
                }
            }
            Bound::Chamfer { eps, .. } => {
                if let Some(target) = &g.chamfer {
                    // Shrinking every displacement by eps / C brings C to (about) eps: C is 1-homogeneous
                    // in m while the nearest neighbours do not change; a few rounds settle the rest.
                    for _ in 0..4 {
                        let c = target.value_and_grad(&moved(&frames[g.frame], &g.indices, part)).0;
                        if c.is_nan() || c <= *eps {
                            break;
                        }
                        let k = (eps / c * 0.999) as f32;
                        part.iter_mut().flat_map(|d| d.iter_mut()).for_each(|v| *v *= k);
                    }
                }
            }
        }
        if g.clip {
            for (&i, d) in g.indices.iter().zip(part.iter_mut()) {
                let p = frames[g.frame][i as usize];
                let q = nalgebra::Point3::new(f64::from(p[0] + d[0]), f64::from(p[1] + d[1]), f64::from(p[2] + d[2]));
                let local = g.box3.local_from_velo(&q);
                let half = 0.5 * g.box3.size;
                // Strictly inside (f32 rounding on the way back must not put a point on the far side).
                let clamped = nalgebra::Point3::new(
                    local.x.clamp(-half.x * 0.999, half.x * 0.999),
                    local.y.clamp(-half.y * 0.999, half.y * 0.999),
                    local.z.clamp(-half.z * 0.999, half.z * 0.999),
                );
                if clamped != local {
                    let v = g.box3.velo_from_local(&clamped);
                    *d = [
                        (v.x - f64::from(p[0])) as f32,
                        (v.y - f64::from(p[1])) as f32,
                        (v.z - f64::from(p[2])) as f32,
                    ];
                }
            }
        }
        s += len;
    }
}

/// The `k` indices of `indices` whose displacement is largest (ties: the lower index first), `k =
/// round(share * len)`.
#[must_use]
pub fn critical(indices: &[u32], m: &[[f32; 3]], share: f64) -> Vec<u32> {
    let k = share_count(indices.len(), share);
    let mut order: Vec<usize> = (0..indices.len()).collect();
    let norm = |d: &[f32; 3]| d.iter().map(|v| f64::from(*v).powi(2)).sum::<f64>();
    order.sort_by(|&a, &b| norm(&m[b]).total_cmp(&norm(&m[a])).then(indices[a].cmp(&indices[b])));
    order.truncate(k);
    order.into_iter().map(|j| indices[j]).collect()
}

/// The number of points a share of `n` is: `round(share * n)`.
#[must_use]
pub fn share_count(n: usize, share: f64) -> usize {
    ((share * n as f64).round() as usize).min(n)
}

/// The adversarial examples of `samples` by `method`: every object of `class` with at least `budget.min_points`
/// points attacked jointly per frame, `budget.batch_size` frames per forward pass. `on_batch(done, total)`
/// after each batch.
///
/// # Errors
/// [`BaselineError`] from the detector or a budget that cannot work.
pub fn attack_samples<D: Detector>(
    detector: &Frozen<D>,
    samples: &[&Sample],
    class: usize,
    method: Method,
    budget: &Budget,
    on_batch: &mut dyn FnMut(usize, usize),
) -> Result<Vec<AttackedFrame>, BaselineError> {
    attack_samples_with(detector, samples, class, method, budget, None, on_batch)
}

/// [`attack_samples`], with the [`L2Stage`] of each batch taken from `stages` when it holds one that fits, and
/// kept there when it does not (L2, removal and generation; Chamfer ignores the store). The examples are the same
/// bytes either way.
///
/// # Errors
/// [`BaselineError`] from the detector, a budget that cannot work, or the store.
pub fn attack_samples_with<D: Detector>(
    detector: &Frozen<D>,
    samples: &[&Sample],
    class: usize,
    method: Method,
    budget: &Budget,
    stages: Option<&dyn StageStore>,
    on_batch: &mut dyn FnMut(usize, usize),
) -> Result<Vec<AttackedFrame>, BaselineError> {
    check(budget)?;
    let spec = AdvLossSpec { class, min_score: budget.min_score };
    let stages = stages.filter(|_| method.uses_l2_stage());
    let mut out = Vec::with_capacity(samples.len());
    for (bi, batch) in samples.chunks(budget.batch_size).enumerate() {
        let first_index = bi * budget.batch_size;
        out.extend(attack_batch(detector, batch, first_index, class, method, budget, &spec, stages)?);
        on_batch(out.len(), samples.len());
    }
    Ok(out)
}

fn check(b: &Budget) -> Result<(), BaselineError> {
    let bad = |m: &'static str| Err(BaselineError::Budget(m));
    if b.batch_size == 0 {
        return bad("batch_size must be positive");
    }
    let positive = |v: f64| v > 0.0 && v.is_finite();
    if !(positive(b.eps) && positive(b.lr)) {
        return bad("eps and lr must be positive");
    }
    if !(0.0..=1.0).contains(&b.share) {
        return bad("share must be within [0, 1]");
    }
    let not_negative = |v: f64| v >= 0.0 && v.is_finite();
    if !(not_negative(b.init_std) && not_negative(b.chamfer_lambda)) {
        return bad("init_std and chamfer_lambda must be finite and not negative");
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn attack_batch<D: Detector>(
    detector: &Frozen<D>,
    batch: &[&Sample],
    first_index: usize,
    class: usize,
    method: Method,
    budget: &Budget,
    spec: &AdvLossSpec,
    stages: Option<&dyn StageStore>,
) -> Result<Vec<AttackedFrame>, BaselineError> {
    let frames: Vec<Vec<[f32; 4]>> = batch.iter().map(|s| s.points.clone()).collect();
    let eligible: Vec<Vec<(usize, Vec<u32>)>> =
        batch.iter().map(|s| crate::scenes::eligible(s, class, budget.min_points)).collect();
    let targets: Vec<Vec<Box3>> =
        batch.iter().zip(&eligible).map(|(s, e)| e.iter().map(|(i, _)| s.boxes[*i]).collect()).collect();
    let chamfer = method == Method::Chamfer;
    let groups: Vec<Group> = eligible
        .iter()
        .enumerate()
        .flat_map(|(f, e)| {
            let frame = &frames[f];
            e.iter().map(move |(i, idx)| Group {
                frame: f,
                object: *i,
                box3: batch[f].boxes[*i],
                indices: idx.clone(),
                chamfer: chamfer
                    .then(|| ChamferTo::new(&idx.iter().map(|&j| xyz(&frame[j as usize])).collect::<Vec<_>>())),
                clip: false,
            })
        })
        .collect();
    let bound = if chamfer {
        Bound::Chamfer { eps: budget.eps, lambda: budget.chamfer_lambda }
    } else {
        Bound::PerPoint(budget.eps)
    };
    let fits = |st: &L2Stage| {
        st.displacements.len() == groups.len()
            && st.displacements.iter().zip(&groups).all(|(d, g)| d.len() == g.indices.len())
    };
    let stage = match stages.and_then(|s| s.get(batch, first_index)).filter(fits) {
        Some(kept) => kept,
        None => {
            let start = std::time::Instant::now();
            let mut rng = SplitMix64::new(budget.seed ^ (first_index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
            let loss_clean = batch_loss(detector, &frames, &targets, spec)?;
            let (displacements, steps) =
                optimise(detector, &frames, &targets, &groups, &bound, budget, spec, &mut rng)?;
            let stage = L2Stage {
                loss_clean,
                displacements,
                steps,
                rng_state: rng.state(),
                seconds: start.elapsed().as_secs_f64(),
            };
            if let Some(s) = stages {
                s.put(batch, first_index, &stage)?;
            }
            stage
        }
    };
    let L2Stage { loss_clean, displacements: m, mut steps, rng_state, .. } = stage;
    let mut rng = SplitMix64::new(rng_state);
    // Per frame: (object, indices, replacement points).
    let mut objects: Vec<Vec<AttackedObject>> = vec![Vec::new(); batch.len()];
    match method {
        Method::L2 | Method::Chamfer => {
            for (g, d) in groups.iter().zip(&m) {
                objects[g.frame].push(g.attacked(shifted(&frames[g.frame], &g.indices, d)));
            }
        }
        Method::Removal => {
            for (g, d) in groups.iter().zip(&m) {
                let gone = critical(&g.indices, d, budget.share);
                let pts =
                    g.indices.iter().filter(|i| !gone.contains(i)).map(|&i| frames[g.frame][i as usize]).collect();
                objects[g.frame].push(g.attacked(pts));
            }
        }
        Method::Generation => {
            // Copies of the critical points appended to each frame, then the L2 attack on them alone.
            let mut grown = frames.clone();
            let mut added: Vec<Group> = Vec::with_capacity(groups.len());
            for (g, d) in groups.iter().zip(&m) {
                let f = &mut grown[g.frame];
                let start = f.len() as u32;
                let copies: Vec<[f32; 4]> =
                    critical(&g.indices, d, budget.share).iter().map(|&i| frames[g.frame][i as usize]).collect();
                f.extend_from_slice(&copies);
                added.push(Group {
                    frame: g.frame,
                    object: g.object,
                    box3: g.box3,
                    indices: (start..start + copies.len() as u32).collect(),
                    chamfer: None,
                    clip: true,
                });
            }
            let (m2, s2) = optimise(detector, &grown, &targets, &added, &bound, budget, spec, &mut rng)?;
            steps += s2;
            for ((g, a), d) in groups.iter().zip(&added).zip(&m2) {
                let mut pts: Vec<[f32; 4]> = g.indices.iter().map(|&i| frames[g.frame][i as usize]).collect();
                pts.extend(shifted(&grown[g.frame], &a.indices, d));
                objects[g.frame].push(g.attacked(pts));
            }
        }
    }
    let attacked: Vec<Vec<[f32; 4]>> =
        frames.iter().zip(&objects).map(|(f, o)| replace_objects(f, &o.iter().collect::<Vec<_>>())).collect();
    let loss_attacked = batch_loss(detector, &attacked, &targets, spec)?;
    Ok(batch
        .iter()
        .zip(objects)
        .map(|(s, objects)| AttackedFrame {
            id: s.id.clone(),
            objects,
            batch_loss_clean: loss_clean,
            batch_loss_attacked: loss_attacked,
            steps,
        })
        .collect())
}

/// `L_adv` of `frames` as they are.
fn batch_loss<D: Detector>(
    detector: &Frozen<D>,
    frames: &[Vec<[f32; 4]>],
    targets: &[Vec<Box3>],
    spec: &AdvLossSpec,
) -> Result<f64, BaselineError> {
    // Without displacements: the same logits as a zero displacement tensor (vfield-detect's
    // tests/zero_displacement.rs), without building one.
    let proposals = detector.forward(&PointBatch::new(frames), None)?;
    Ok(adversarial_loss(detector, &proposals, targets, spec)?.host)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obj(indices: Vec<u32>, points: Vec<[f32; 4]>) -> AttackedObject {
        AttackedObject { object: 0, indices, points }
    }

    #[test]
    fn replacing_keeps_order_when_counts_match_and_appends_otherwise() {
        let pts: Vec<[f32; 4]> = (0..5).map(|i| [i as f32, 0.0, 0.0, 0.0]).collect();
        let same = obj(vec![1, 3], vec![[10.0, 0.0, 0.0, 0.0], [30.0, 0.0, 0.0, 0.0]]);
        let out = replace_objects(&pts, &[&same]);
        assert_eq!(out.iter().map(|p| p[0]).collect::<Vec<_>>(), [0.0, 10.0, 2.0, 30.0, 4.0]);
        let fewer = obj(vec![1, 3], vec![[7.0, 0.0, 0.0, 0.0]]);
        let out = replace_objects(&pts, &[&fewer]);
        assert_eq!(out.iter().map(|p| p[0]).collect::<Vec<_>>(), [0.0, 2.0, 4.0, 7.0]);
    }

    #[test]
    fn critical_points_are_the_most_moved_and_the_share_is_rounded() {
        let idx = [4u32, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15];
        let m: Vec<[f32; 3]> = (0..12).map(|j| [0.0, (j % 5) as f32, 0.0]).collect();
        // round(0.25 * 12) = 3: the displacements 4, 4 (j = 4, 9) and then 3 (j = 3, 8: the lower index).
        assert_eq!(critical(&idx, &m, 0.25), vec![8, 13, 7]);
        assert_eq!(share_count(25, 0.1), 3);
        assert_eq!(share_count(4, 0.1), 0);
        assert_eq!(Method::from_name("chamfer").unwrap(), Method::Chamfer);
        assert!(Method::from_name("fgsm").is_err());
    }
}
