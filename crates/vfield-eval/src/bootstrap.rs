//! Bootstrap confidence intervals of every AP over frames, and of the paired differences between detectors
//! evaluated on the same frames.
//!
//! A resample draws `n` of the `n` evaluated frames with replacement, and every AP of the evaluation is
//! recomputed on it with the devkit's rules ([`crate::devkit::eval_selected`]: a frame drawn twice counts twice,
//! its ground truth and its detections alike; the score thresholds are the resample's own). The interval is the
//! percentile interval of the resampled APs (linear interpolation between order statistics, numpy's default),
//! with their standard deviation beside it. Frames are the unit because objects of one frame are not independent
//! (one scene, one sensor pass). Several prediction sets of the same frames are resampled with the same draws, so
//! the interval of a difference (set k minus set 0) is the paired one: it is much narrower than the two sets'
//! intervals together when the detectors agree on which frames are hard, and a difference whose interval
//! excludes 0 is not the luck of which frames were drawn.
//!
//! Resample `r` draws from its own generator (seeded from `(seed, r)`), so the intervals are the same for any
//! thread count.

use std::collections::BTreeMap;

use rayon::prelude::*;
use serde::Serialize;
use vfield_geom::rng::SplitMix64;

use crate::breakdown::group_indices;
use crate::config::{Difficulty, EvalConfig, Metric};
use crate::devkit::{Curves, FrameProblem, eval_selected};
use crate::devkit::{ap_r11, ap_r40};
use crate::error::EvalError;
use crate::kitti::{ApRow, PreparedFrames, ap_rows, devkit_runs, row_curve, row_layout, ser_difficulty, ser_metric};

/// How many resamples, at what confidence, from which seed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BootstrapSpec {
    /// Resamples (at least 2; 1000 by default: the 2.5 % and 97.5 % quantiles then lie 25 draws from each end).
    pub resamples: usize,
    /// Coverage of the interval, in (0, 1) (default 0.95).
    pub confidence: f64,
    /// Seed of the draws.
    pub seed: u64,
}

impl Default for BootstrapSpec {
    fn default() -> Self {
        Self { resamples: 1000, confidence: 0.95, seed: 0 }
    }
}

/// A percentile interval with the standard deviation of the resampled values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Interval {
    /// Lower bound (the `(1 - confidence) / 2` quantile).
    pub lo: f64,
    /// Upper bound (the `(1 + confidence) / 2` quantile).
    pub hi: f64,
    /// Standard deviation of the resampled values (`n - 1` in the denominator).
    pub std: f64,
}

impl Interval {
    /// The interval of `values` (sorted in place) at `confidence`; all zeros for no value.
    #[must_use]
    pub fn of(values: &mut [f64], confidence: f64) -> Self {
        if values.is_empty() {
            return Self { lo: 0.0, hi: 0.0, std: 0.0 };
        }
        values.sort_by(f64::total_cmp);
        let tail = (1.0 - confidence) / 2.0;
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
        Self { lo: quantile(values, tail), hi: quantile(values, 1.0 - tail), std: var.sqrt() }
    }

    /// Whether `value` lies outside the interval (for a difference: whether it is more than sampling noise).
    #[must_use]
    pub fn excludes(&self, value: f64) -> bool {
        value < self.lo || value > self.hi
    }
}

/// numpy's default (`linear`) quantile of sorted values.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let h = (sorted.len() - 1) as f64 * q.clamp(0.0, 1.0);
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
    let i = h.floor() as usize;
    let next = sorted.get(i + 1).copied().unwrap_or(sorted[i]);
    sorted[i] + (h - i as f64) * (next - sorted[i])
}

/// One AP figure with its intervals.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RowInterval {
    /// Class name.
    pub class: String,
    /// Metric.
    #[serde(serialize_with = "ser_metric")]
    pub metric: Metric,
    /// Minimum overlap.
    pub iou: f64,
    /// Difficulty.
    #[serde(serialize_with = "ser_difficulty")]
    pub difficulty: Difficulty,
    /// AP R40 on all frames (for a difference: set k's minus set 0's), percent.
    pub ap_r40: f64,
    /// Its interval.
    pub ap_r40_ci: Interval,
    /// AP R11 on all frames (or the difference), percent.
    pub ap_r11: f64,
    /// Its interval.
    pub ap_r11_ci: Interval,
    /// Ground truth counted on all frames (of the set; for a difference, of set k).
    pub num_gt: usize,
}

/// The intervals of one or more prediction sets of the same frames.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Bootstrap {
    /// How it was drawn.
    pub spec: BootstrapSpec,
    /// Frames resampled.
    pub frames: usize,
    /// Per set, its rows in the order of its [`crate::Evaluation`].
    pub sets: Vec<Vec<RowInterval>>,
    /// Per set k >= 1, set k minus set 0, paired (the same draws for both), for each of set k's rows that set 0
    /// has too (an AOS row exists only where the set's predictions carry orientations).
    pub differences: Vec<Vec<RowInterval>>,
}

impl Bootstrap {
    /// The interval row of set `set` for a class / metric / difficulty.
    #[must_use]
    pub fn get(&self, set: usize, class: &str, metric: Metric, difficulty: Difficulty) -> Option<&RowInterval> {
        self.sets.get(set)?.iter().find(|r| r.class == class && r.metric == metric && r.difficulty == difficulty)
    }

    /// The paired difference of set `set` (>= 1) minus set 0.
    #[must_use]
    pub fn difference(&self, set: usize, class: &str, metric: Metric, difficulty: Difficulty) -> Option<&RowInterval> {
        self.differences
            .get(set.checked_sub(1)?)?
            .iter()
            .find(|r| r.class == class && r.metric == metric && r.difficulty == difficulty)
    }
}

/// One resample's figures: `[set][row] = (AP R40, AP R11)`.
type Draw = Vec<Vec<(f64, f64)>>;

/// The generator of resample `r`: its own stream, whatever thread draws it.
fn resample_rng(seed: u64, r: usize) -> SplitMix64 {
    let mut mix = SplitMix64::new(seed ^ (r as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    SplitMix64::new(mix.next_u64())
}

/// Bootstrap intervals of every AP of `config` for each prediction set (all of the same frames: same ids in the
/// same order, same ground truth), on `subset` (all frames when `None`), and of each set's paired difference to
/// the first.
///
/// # Errors
/// [`EvalError::Config`] for no set, sets of other frames, fewer than 2 resamples, a confidence outside (0, 1)
/// or no frame; as [`PreparedFrames::evaluate`] otherwise.
pub fn bootstrap(
    sets: &[&PreparedFrames<'_>],
    subset: Option<&[usize]>,
    config: &EvalConfig,
    spec: &BootstrapSpec,
) -> Result<Bootstrap, EvalError> {
    let idx = checked_indices(sets, subset, spec)?;
    let views: Vec<(&PreparedFrames<'_>, &[usize])> = sets.iter().map(|s| (*s, idx.as_slice())).collect();
    resample_views(&views, config, spec)
}

/// The clean / crash effect of damage on twin scenes: `pairs` are `(clean frame, damaged frame)` indices into
/// `set`'s frames, the same scene with and without its damage. A resample draws pairs with replacement and
/// evaluates the clean frames and the damaged frames of the draw, so the interval of the difference (crash minus
/// clean, in `differences[0]`) is paired by scene: the sampling of scenes cancels, and what is left is the damage.
/// `sets[0]` holds the clean frames' intervals, `sets[1]` the damaged frames'.
///
/// # Errors
/// As [`bootstrap`]; [`EvalError::Config`] for no pair or an index past the frames.
pub fn bootstrap_twins(
    set: &PreparedFrames<'_>,
    pairs: &[(usize, usize)],
    config: &EvalConfig,
    spec: &BootstrapSpec,
) -> Result<Bootstrap, EvalError> {
    check_spec(spec)?;
    if pairs.is_empty() {
        return Err(EvalError::Config("bootstrap: no twin pair to resample".into()));
    }
    if let Some(&(c, d)) = pairs.iter().find(|&&(c, d)| c.max(d) >= set.frames.len()) {
        return Err(EvalError::Config(format!(
            "bootstrap: twin pair ({c}, {d}) is past the {} frames",
            set.frames.len()
        )));
    }
    let clean: Vec<usize> = pairs.iter().map(|p| p.0).collect();
    let crash: Vec<usize> = pairs.iter().map(|p| p.1).collect();
    resample_views(&[(set, clean.as_slice()), (set, crash.as_slice())], config, spec)
}

/// The frame indices to resample (`subset`, or all frames; those past the frames dropped), after checking the
/// spec and that every set is of the first set's frames.
fn checked_indices(
    sets: &[&PreparedFrames<'_>],
    subset: Option<&[usize]>,
    spec: &BootstrapSpec,
) -> Result<Vec<usize>, EvalError> {
    let first = sets.first().ok_or_else(|| EvalError::Config("bootstrap: no prediction set".into()))?;
    check_spec(spec)?;
    for (k, s) in sets.iter().enumerate().skip(1) {
        let same = s.frames.len() == first.frames.len()
            && s.frames.iter().zip(first.frames).all(|(a, b)| a.id == b.id && a.gt == b.gt);
        if !same {
            return Err(EvalError::Config(format!(
                "bootstrap: prediction set {k} is not of the frames of set 0 (other ids, order or ground truth)"
            )));
        }
    }
    let idx: Vec<usize> = subset
        .map_or_else(|| (0..first.frames.len()).collect(), <[usize]>::to_vec)
        .into_iter()
        .filter(|&k| k < first.frames.len())
        .collect();
    if idx.is_empty() {
        return Err(EvalError::Config("bootstrap: no frame to resample".into()));
    }
    Ok(idx)
}

fn check_spec(spec: &BootstrapSpec) -> Result<(), EvalError> {
    if spec.resamples < 2 {
        return Err(EvalError::Config(format!("bootstrap: {} resamples (at least 2)", spec.resamples)));
    }
    if !(spec.confidence > 0.0 && spec.confidence < 1.0) {
        return Err(EvalError::Config(format!("bootstrap: confidence {} is not in (0, 1)", spec.confidence)));
    }
    Ok(())
}

/// What resampling the views gave: each view's rows on all its frames, every resample's figures, and which run
/// and metric each view's row is (to pair rows of views with and without AOS).
struct Resampled {
    frames: usize,
    full: Vec<Vec<ApRow>>,
    draws: Vec<Draw>,
    layouts: Vec<Vec<(usize, Metric)>>,
}

impl Resampled {
    /// View `k`'s figure of its row `i`: in a resample, or on all frames.
    fn of(&self, k: usize, i: usize, draw: Option<&Draw>) -> (f64, f64) {
        draw.map_or((self.full[k][i].ap_r40, self.full[k][i].ap_r11), |d| d[k][i])
    }

    /// For each of view `k`'s rows that view `j` has too: (its index in `k`, its index in `j`).
    fn paired_rows(&self, k: usize, j: usize) -> Vec<(usize, usize)> {
        self.layouts[k]
            .iter()
            .enumerate()
            .filter_map(|(i, slot)| Some((i, self.layouts[j].iter().position(|s| s == slot)?)))
            .collect()
    }
}

/// Resamples positions `0..m` of every view (a prediction set and `m` of its frame indices) with the same draws.
/// Each view's matching problems are built once: its figures on all frames and in every resample come from them.
fn resample(
    views: &[(&PreparedFrames<'_>, &[usize])],
    config: &EvalConfig,
    spec: &BootstrapSpec,
) -> Result<Resampled, EvalError> {
    let m = views.first().map_or(0, |v| v.1.len());
    let runs = devkit_runs(config);
    let aos: Vec<bool> = views.iter().map(|(s, idx)| s.check(Some(idx), config)).collect::<Result<_, _>>()?;
    // problems[view][run][position in the view's indices]
    let problems: Vec<Vec<Vec<FrameProblem>>> = views
        .iter()
        .map(|(s, idx)| {
            runs.par_iter()
                .map(|&(c, difficulty, metric)| {
                    let class = &config.classes[c];
                    s.problems(Some(idx), class, difficulty, metric, class.iou(metric))
                })
                .collect()
        })
        .collect();
    let layouts: Vec<Vec<(usize, Metric)>> = aos.iter().map(|&a| row_layout(config, &runs, a)).collect();
    // One view's curves over a selection of its positions.
    let curves_of = |v: usize, picks: Option<&[usize]>| -> Vec<Curves> {
        runs.iter()
            .zip(&problems[v])
            .map(|(&(_, _, metric), ps)| {
                let aos = aos[v] && metric == Metric::Bbox2d;
                match picks {
                    Some(p) => eval_selected(p.iter().map(|&k| &ps[k]), aos),
                    None => eval_selected(ps.iter(), aos),
                }
            })
            .collect()
    };
    // The rows on all frames: what `PreparedFrames::evaluate` gives for the view's indices.
    let full: Vec<Vec<ApRow>> = (0..views.len()).map(|v| ap_rows(config, &runs, &curves_of(v, None), aos[v])).collect();
    // draws[r][view][row] = (R40, R11)
    let draws: Vec<Draw> = (0..spec.resamples)
        .into_par_iter()
        .map(|r| {
            let mut rng = resample_rng(spec.seed, r);
            let picks: Vec<usize> = (0..m).map(|_| rng.below(m)).collect();
            (0..views.len())
                .map(|v| {
                    let curves = curves_of(v, Some(&picks));
                    layouts[v]
                        .iter()
                        .map(|&(k, metric)| {
                            let prec = row_curve(&curves[k], metric);
                            (ap_r40(prec), ap_r11(prec))
                        })
                        .collect()
                })
                .collect()
        })
        .collect();
    Ok(Resampled { frames: m, full, draws, layouts })
}

/// [`resample`], then each view's intervals and each view's paired difference to the first.
fn resample_views(
    views: &[(&PreparedFrames<'_>, &[usize])],
    config: &EvalConfig,
    spec: &BootstrapSpec,
) -> Result<Bootstrap, EvalError> {
    let rs = resample(views, config, spec)?;
    let sets_out: Vec<Vec<RowInterval>> = (0..views.len())
        .map(|k| interval_rows(rs.full[k].iter().collect(), &rs.draws, spec.confidence, |i, d| rs.of(k, i, d)))
        .collect();
    // A difference pairs the rows of the same run and metric (a view without AOS has no AOS row to pair).
    let differences: Vec<Vec<RowInterval>> = (1..views.len())
        .map(|k| {
            let pairs = rs.paired_rows(k, 0);
            let rows: Vec<&ApRow> = pairs.iter().map(|&(i, _)| &rs.full[k][i]).collect();
            interval_rows(rows, &rs.draws, spec.confidence, |p, d| {
                let (i, j) = pairs[p];
                let (a, b) = (rs.of(0, j, d), rs.of(k, i, d));
                (b.0 - a.0, b.1 - a.1)
            })
        })
        .collect();
    Ok(Bootstrap { spec: *spec, frames: rs.frames, sets: sets_out, differences })
}

/// The mean over pairs of detectors of their paired difference, with its interval over frames.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PairedMean {
    /// How it was drawn.
    pub spec: BootstrapSpec,
    /// Frames resampled.
    pub frames: usize,
    /// Pairs averaged.
    pub pairs: usize,
    /// Per AP row that every set of every pair has: the mean over pairs of (second minus first), on all frames,
    /// and its interval (every set resampled with the same draws); `num_gt` is the first pair's first set's.
    pub rows: Vec<RowInterval>,
}

impl PairedMean {
    /// The row of a class / metric / difficulty.
    #[must_use]
    pub fn get(&self, class: &str, metric: Metric, difficulty: Difficulty) -> Option<&RowInterval> {
        self.rows.iter().find(|r| r.class == class && r.metric == metric && r.difficulty == difficulty)
    }
}

/// The difference between two detectors that seeds of a training make, measured on one test set: for pairs
/// `(base_k, other_k)` (seed `k` of each; all of the same frames), the mean over `k` of `AP(other_k) - AP(base_k)`
/// and its bootstrap interval, every set resampled with the same draws of frames. Its interval is the test set's
/// sampling of that mean; the seeds' spread of the differences is the training's, which the interval leaves out.
/// On `subset` of the frames (all when `None`).
///
/// # Errors
/// As [`bootstrap`]; [`EvalError::Config`] for no pair.
pub fn bootstrap_pairs(
    pairs: &[(&PreparedFrames<'_>, &PreparedFrames<'_>)],
    subset: Option<&[usize]>,
    config: &EvalConfig,
    spec: &BootstrapSpec,
) -> Result<PairedMean, EvalError> {
    if pairs.is_empty() {
        return Err(EvalError::Config("bootstrap: no pair of prediction sets".into()));
    }
    let sets: Vec<&PreparedFrames<'_>> = pairs.iter().flat_map(|&(a, b)| [a, b]).collect();
    let idx = checked_indices(&sets, subset, spec)?;
    let views: Vec<(&PreparedFrames<'_>, &[usize])> = sets.iter().map(|s| (*s, idx.as_slice())).collect();
    let rs = resample(&views, config, spec)?;
    // The rows of the first base that every other set has: (index in each view).
    let slots: Vec<Vec<usize>> = (0..rs.layouts[0].len())
        .filter_map(|i| {
            let slot = rs.layouts[0][i];
            rs.layouts.iter().map(|l| l.iter().position(|s| *s == slot)).collect::<Option<Vec<usize>>>()
        })
        .collect();
    let n = pairs.len() as f64;
    let rows: Vec<&ApRow> = slots.iter().map(|at| &rs.full[0][at[0]]).collect();
    let rows = interval_rows(rows, &rs.draws, spec.confidence, |p, d| {
        let at = &slots[p];
        let (mut r40, mut r11) = (0.0, 0.0);
        for k in 0..pairs.len() {
            let (a, b) = (rs.of(2 * k, at[2 * k], d), rs.of(2 * k + 1, at[2 * k + 1], d));
            r40 += b.0 - a.0;
            r11 += b.1 - a.1;
        }
        (r40 / n, r11 / n)
    });
    Ok(PairedMean { spec: *spec, frames: rs.frames, pairs: pairs.len(), rows })
}

/// [`bootstrap_pairs`] of every group of the first set's frames, each resampling its own frames.
///
/// # Errors
/// As [`bootstrap_pairs`].
pub fn bootstrap_pairs_groups(
    pairs: &[(&PreparedFrames<'_>, &PreparedFrames<'_>)],
    config: &EvalConfig,
    spec: &BootstrapSpec,
) -> Result<BTreeMap<String, PairedMean>, EvalError> {
    let first = pairs.first().ok_or_else(|| EvalError::Config("bootstrap: no pair of prediction sets".into()))?.0;
    let mut out = BTreeMap::new();
    for (group, idx) in group_indices(first.frames) {
        out.insert(group, bootstrap_pairs(pairs, Some(&idx), config, spec)?);
    }
    Ok(out)
}

/// [`bootstrap`] of every group of the first set's frames ([`crate::breakdown::group_indices`]), each
/// resampling its own frames; the same seed for every group.
///
/// # Errors
/// As [`bootstrap`].
pub fn bootstrap_groups(
    sets: &[&PreparedFrames<'_>],
    config: &EvalConfig,
    spec: &BootstrapSpec,
) -> Result<BTreeMap<String, Bootstrap>, EvalError> {
    let first = sets.first().ok_or_else(|| EvalError::Config("bootstrap: no prediction set".into()))?;
    let mut out = BTreeMap::new();
    for (group, idx) in group_indices(first.frames) {
        out.insert(group, bootstrap(sets, Some(&idx), config, spec)?);
    }
    Ok(out)
}

/// The intervals of `rows`, row `i`'s from `figure(i, None)` (on all frames) and `figure(i, Some(draw))` (per
/// resample).
fn interval_rows(
    rows: Vec<&ApRow>,
    draws: &[Draw],
    confidence: f64,
    figure: impl Fn(usize, Option<&Draw>) -> (f64, f64),
) -> Vec<RowInterval> {
    rows.into_iter()
        .enumerate()
        .map(|(i, row)| {
            let (mut r40, mut r11): (Vec<f64>, Vec<f64>) = draws.iter().map(|d| figure(i, Some(d))).unzip();
            let (ap_r40, ap_r11) = figure(i, None);
            RowInterval {
                class: row.class.clone(),
                metric: row.metric,
                iou: row.iou,
                difficulty: row.difficulty,
                ap_r40,
                ap_r40_ci: Interval::of(&mut r40, confidence),
                ap_r11,
                ap_r11_ci: Interval::of(&mut r11, confidence),
                num_gt: row.num_gt,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate_like_numpy() {
        let mut v: Vec<f64> = (0..=10).rev().map(f64::from).collect();
        let i = Interval::of(&mut v, 0.8);
        // numpy.quantile(range(11), [0.1, 0.9]) = [1.0, 9.0]; std (ddof 1) = 3.3166...
        assert!((i.lo - 1.0).abs() < 1e-12 && (i.hi - 9.0).abs() < 1e-12, "{i:?}");
        assert!((i.std - 11.0f64.sqrt()).abs() < 1e-12, "{i:?}");
        let mut w = [0.0, 1.0];
        let j = Interval::of(&mut w, 0.5);
        assert!((j.lo - 0.25).abs() < 1e-12 && (j.hi - 0.75).abs() < 1e-12, "{j:?}");
        assert!(j.excludes(0.8) && !j.excludes(0.5));
        assert_eq!(Interval::of(&mut [], 0.9), Interval { lo: 0.0, hi: 0.0, std: 0.0 });
    }

    #[test]
    fn resample_streams_differ() {
        let a: Vec<u64> = (0..4).map(|_| resample_rng(1, 0).next_u64()).collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]), "same (seed, r), same stream");
        assert_ne!(resample_rng(1, 0).next_u64(), resample_rng(1, 1).next_u64());
        assert_ne!(resample_rng(1, 0).next_u64(), resample_rng(2, 0).next_u64());
    }
}
