//! Where a detector's 3D AP goes: the box errors of matched detections, parameter by parameter, and "oracle"
//! APs, the AP after replacing one group of a matched detection's parameters by the ground truth's.
//! Details: docs/EVALUATION.md, "Module notes", `diagnose`.

use vfield_geom::{Box3, wrap_angle};

use crate::config::{ClassSpec, Difficulty, EvalConfig, Metric};
use crate::error::EvalError;
use crate::kitti::{Evaluation, evaluate};
use crate::object::EvalFrame;

/// How detections are paired with ground truth.
#[derive(Debug, Clone, PartialEq)]
pub struct MatchSpec {
    /// Class (compared case-insensitively, as in the evaluation).
    pub class: String,
    /// Largest BEV distance between the two centres, metres.
    pub max_center_m: f64,
    /// Smallest detection score.
    pub min_score: f64,
}

impl MatchSpec {
    /// 1 m between the centres and a score of at least 0.3.
    #[must_use]
    pub fn new(class: &str) -> Self {
        Self { class: class.to_string(), max_center_m: 1.0, min_score: 0.3 }
    }
}

/// One detection paired with one ground-truth box: indices into a frame's `gt` and `dt`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pair {
    /// Frame index.
    pub frame: usize,
    /// Index into the frame's ground truth.
    pub gt: usize,
    /// Index into the frame's detections.
    pub dt: usize,
}

/// Greedy one-to-one pairs, nearest BEV centres first (ties by index, so the result is deterministic).
#[must_use]
pub fn match_detections(frames: &[EvalFrame], spec: &MatchSpec) -> Vec<Pair> {
    let mut out = Vec::new();
    for (fi, f) in frames.iter().enumerate() {
        let gts: Vec<(usize, &Box3)> =
            f.gt.iter()
                .enumerate()
                .filter(|(_, o)| o.class_name.eq_ignore_ascii_case(&spec.class))
                .filter_map(|(i, o)| o.box3.as_ref().map(|b| (i, b)))
                .collect();
        let dts: Vec<(usize, &Box3)> =
            f.dt.iter()
                .enumerate()
                .filter(|(_, o)| o.class_name.eq_ignore_ascii_case(&spec.class) && o.score >= spec.min_score)
                .filter_map(|(i, o)| o.box3.as_ref().map(|b| (i, b)))
                .collect();
        let mut cand = Vec::new();
        for &(gi, g) in &gts {
            for &(di, d) in &dts {
                let dist = (d.center.x - g.center.x).hypot(d.center.y - g.center.y);
                if dist <= spec.max_center_m {
                    cand.push((dist, gi, di));
                }
            }
        }
        cand.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        let (mut used_g, mut used_d) = (vec![false; f.gt.len()], vec![false; f.dt.len()]);
        for (_, gi, di) in cand {
            if !used_g[gi] && !used_d[di] {
                used_g[gi] = true;
                used_d[di] = true;
                out.push(Pair { frame: fi, gt: gi, dt: di });
            }
        }
    }
    out.sort_by_key(|p| (p.frame, p.gt));
    out
}

/// The box parameters whose errors are reported, in this order.
pub const PARAMETERS: [&str; 9] =
    ["across the ray", "along the ray", "bottom", "top", "length", "width", "height", "yaw (mod pi)", "heading flip"];

/// Statistics of one parameter's error over the matched pairs.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ErrorStat {
    /// Parameter name (one of [`PARAMETERS`]).
    pub name: &'static str,
    /// Mean signed error (`detection - ground truth`; metres, radians for the yaw; for the heading flip the
    /// fraction of pairs whose headings differ by more than pi / 2).
    pub mean: f64,
    /// Median of the absolute error.
    pub median_abs: f64,
    /// 90th percentile of the absolute error (linear interpolation, as numpy's default).
    pub p90_abs: f64,
    /// Sample standard deviation of the signed error (`n - 1`; 0 for one pair, `NaN` for none): `std /
    /// sqrt(matched)` is the standard error of `mean`.
    pub std: f64,
}

/// The errors of the matched detections of one class.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BoxErrors {
    /// Class.
    pub class: String,
    /// Ground-truth boxes of the class (DontCare excluded).
    pub gt: usize,
    /// Matched pairs.
    pub matched: usize,
    /// One entry per parameter, in the order of [`PARAMETERS`].
    pub stats: Vec<ErrorStat>,
    /// Median of the vertical IoU (the overlap of the two height intervals over their union).
    pub vertical_iou_median: f64,
    /// 10th percentile of the vertical IoU.
    pub vertical_iou_p10: f64,
}

/// `q`-quantile of sorted values with linear interpolation (numpy's default); `NaN` for no values.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

fn sorted(mut v: Vec<f64>) -> Vec<f64> {
    v.sort_by(f64::total_cmp);
    v
}

/// The unit horizontal view ray to a ground-truth box's centre (+y for a box at the sensor).
fn ray_of(g: &Box3) -> (f64, f64) {
    let r = g.bev_distance();
    if r > 1e-9 { (g.center.x / r, g.center.y / r) } else { (0.0, 1.0) }
}

/// Signed errors of one pair, in the order of [`PARAMETERS`] (the heading flip is 1 or 0).
fn pair_errors(g: &Box3, d: &Box3) -> [f64; 9] {
    let (dx, dy) = (d.center.x - g.center.x, d.center.y - g.center.y);
    let (ux, uy) = ray_of(g);
    let along = dx * ux + dy * uy;
    let across = -dx * uy + dy * ux;
    let dyaw = wrap_angle(d.yaw - g.yaw);
    let mod_pi = wrap_angle(2.0 * dyaw) / 2.0;
    [
        across,
        along,
        d.bottom_z() - g.bottom_z(),
        d.top_z() - g.top_z(),
        d.size.x - g.size.x,
        d.size.y - g.size.y,
        d.size.z - g.size.z,
        mod_pi,
        if dyaw.abs() > std::f64::consts::FRAC_PI_2 { 1.0 } else { 0.0 },
    ]
}

fn vertical_iou(g: &Box3, d: &Box3) -> f64 {
    let inter = (g.top_z().min(d.top_z()) - g.bottom_z().max(d.bottom_z())).max(0.0);
    let union = g.size.z + d.size.z - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

fn boxes(frames: &[EvalFrame], p: &Pair) -> Option<(Box3, Box3)> {
    let f = &frames[p.frame];
    Some((f.gt.get(p.gt)?.box3?, f.dt.get(p.dt)?.box3?))
}

/// The error statistics of `pairs` (from [`match_detections`] on the same frames).
#[must_use]
pub fn box_errors(frames: &[EvalFrame], spec: &MatchSpec, pairs: &[Pair]) -> BoxErrors {
    let gt = frames
        .iter()
        .flat_map(|f| &f.gt)
        .filter(|o| o.class_name.eq_ignore_ascii_case(&spec.class) && o.box3.is_some())
        .count();
    let mut cols: Vec<Vec<f64>> = vec![Vec::new(); PARAMETERS.len()];
    let mut viou = Vec::new();
    for p in pairs {
        let Some((g, d)) = boxes(frames, p) else { continue };
        for (c, e) in cols.iter_mut().zip(pair_errors(&g, &d)) {
            c.push(e);
        }
        viou.push(vertical_iou(&g, &d));
    }
    let stats = PARAMETERS
        .iter()
        .zip(cols)
        .map(|(&name, c)| {
            let n = c.len().max(1) as f64;
            let mean = c.iter().sum::<f64>() / n;
            let var = match c.len() {
                0 => f64::NAN,
                1 => 0.0,
                _ => c.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / (n - 1.0),
            };
            let abs = sorted(c.iter().map(|e| e.abs()).collect());
            ErrorStat { name, mean, median_abs: quantile(&abs, 0.5), p90_abs: quantile(&abs, 0.9), std: var.sqrt() }
        })
        .collect();
    let viou = sorted(viou);
    BoxErrors {
        class: spec.class.clone(),
        gt,
        matched: viou.len(),
        stats,
        vertical_iou_median: quantile(&viou, 0.5),
        vertical_iou_p10: quantile(&viou, 0.1),
    }
}

/// A group of box parameters an oracle copies from the ground truth into the matched detection.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Oracle {
    /// Bottom and height (so the whole vertical extent).
    Vertical,
    /// Length, keeping the face nearer the sensor where it is (the face a LiDAR sees of a car ahead): the
    /// centre moves along the detection's own heading by half the length change.
    Length,
    /// Width, keeping the centre.
    Width,
    /// Yaw modulo pi (the box's footprint turns; which end is the front is kept).
    Yaw,
    /// The range: the centre slides along the horizontal view ray to the ground truth's centre (the error
    /// across the ray is kept). Says what a box placed too near or too far costs, as augmentation that slides
    /// points along the rays might teach.
    Range,
    /// The whole BEV footprint: centre x / y, length, width and yaw.
    Footprint,
}

impl Oracle {
    /// Short name for tables.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Vertical => "vertical (bottom, height)",
            Self::Length => "length (near face kept)",
            Self::Width => "width",
            Self::Yaw => "yaw (mod pi)",
            Self::Range => "range (along the ray)",
            Self::Footprint => "BEV footprint (x, y, l, w, yaw)",
        }
    }
}

fn apply(o: Oracle, g: &Box3, d: &mut Box3) {
    match o {
        Oracle::Vertical => {
            d.center.z = g.center.z;
            d.size.z = g.size.z;
        }
        Oracle::Length => {
            let (s, c) = d.yaw.sin_cos();
            let toward = d.center.x * c + d.center.y * s;
            // Moving along +heading goes away from the sensor when `toward > 0`: the far face is that way.
            let sign = if toward >= 0.0 { 1.0 } else { -1.0 };
            let shift = sign * 0.5 * (g.size.x - d.size.x);
            d.center.x += shift * c;
            d.center.y += shift * s;
            d.size.x = g.size.x;
        }
        Oracle::Width => d.size.y = g.size.y,
        Oracle::Yaw => {
            let dyaw = wrap_angle(d.yaw - g.yaw);
            d.yaw = wrap_angle(d.yaw - wrap_angle(2.0 * dyaw) / 2.0);
        }
        Oracle::Range => {
            let (ux, uy) = ray_of(g);
            let along = (d.center.x - g.center.x) * ux + (d.center.y - g.center.y) * uy;
            d.center.x -= along * ux;
            d.center.y -= along * uy;
        }
        Oracle::Footprint => {
            let flipped = wrap_angle(d.yaw - g.yaw).abs() > std::f64::consts::FRAC_PI_2;
            d.center.x = g.center.x;
            d.center.y = g.center.y;
            d.size.x = g.size.x;
            d.size.y = g.size.y;
            d.yaw = if flipped { wrap_angle(g.yaw + std::f64::consts::PI) } else { g.yaw };
        }
    }
}

/// The frames with the oracles applied, in order, to every pair.
#[must_use]
pub fn with_oracles(frames: &[EvalFrame], pairs: &[Pair], oracles: &[Oracle]) -> Vec<EvalFrame> {
    let mut out = frames.to_vec();
    for p in pairs {
        let Some(g) = frames[p.frame].gt.get(p.gt).and_then(|o| o.box3) else { continue };
        let Some(d) = out[p.frame].dt.get_mut(p.dt).and_then(|o| o.box3.as_mut()) else { continue };
        for &o in oracles {
            apply(o, &g, d);
        }
    }
    out
}

/// The oracle sets reported by [`diagnose`]: none, each parameter group alone, and vertical with length.
pub const ORACLE_SETS: [&[Oracle]; 8] = [
    &[],
    &[Oracle::Vertical],
    &[Oracle::Length],
    &[Oracle::Width],
    &[Oracle::Yaw],
    &[Oracle::Range],
    &[Oracle::Footprint],
    &[Oracle::Vertical, Oracle::Length],
];

/// One row of the oracle table: the BEV and 3D AP R40 with a set of oracles.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct OracleRow {
    /// `as predicted`, or the oracles' names joined with ` + `.
    pub oracles: String,
    /// BEV AP R40, percent.
    pub bev_r40: f64,
    /// 3D AP R40, percent.
    pub box3d_r40: f64,
}

/// Errors and oracle APs of one class.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Diagnosis {
    /// The errors.
    pub errors: BoxErrors,
    /// Difficulty of the APs.
    pub difficulty: String,
    /// IoU threshold of the APs.
    pub iou: f64,
    /// One row per entry of [`ORACLE_SETS`].
    pub oracles: Vec<OracleRow>,
}

/// Errors and the oracle table for `class` at `difficulty` (its BEV / 3D threshold).
///
/// # Errors
/// An unusable configuration (e.g. a KITTI difficulty on frames without 2D boxes).
pub fn diagnose(
    frames: &[EvalFrame],
    class: &ClassSpec,
    difficulty: Difficulty,
    spec: &MatchSpec,
) -> Result<Diagnosis, EvalError> {
    let pairs = match_detections(frames, spec);
    let errors = box_errors(frames, spec, &pairs);
    let cfg = EvalConfig {
        classes: vec![class.clone()],
        metrics: vec![Metric::Bev, Metric::Box3d],
        difficulties: vec![difficulty],
    };
    let ap = |e: &Evaluation, m: Metric| e.get(&class.name, m, difficulty).map_or(f64::NAN, |r| r.ap_r40);
    let mut oracles = Vec::new();
    for set in ORACLE_SETS {
        let e = evaluate(&with_oracles(frames, &pairs, set), &cfg)?;
        let name = if set.is_empty() {
            "as predicted".to_string()
        } else {
            set.iter().map(|o| o.name()).collect::<Vec<_>>().join(" + ")
        };
        oracles.push(OracleRow { oracles: name, bev_r40: ap(&e, Metric::Bev), box3d_r40: ap(&e, Metric::Box3d) });
    }
    Ok(Diagnosis { errors, difficulty: difficulty.name(), iou: class.iou_3d, oracles })
}

/// Markdown tables of a diagnosis.
#[must_use]
pub fn markdown(d: &Diagnosis, spec: &MatchSpec) -> String {
    let e = &d.errors;
    let mut s = format!(
        "**Box errors, {}** ({} of {} ground-truth boxes matched: a detection with score >= {} whose BEV centre is \
         within {} m; detection - ground truth, metres / radians)\n\n\
         | parameter | mean | median abs | 90th pct abs | std |\n|---|---:|---:|---:|---:|\n",
        e.class, e.matched, e.gt, spec.min_score, spec.max_center_m
    );
    for st in &e.stats {
        if st.name == "heading flip" {
            s.push_str(&format!("| {} (fraction) | {:.3} | | | |\n", st.name, st.mean));
        } else {
            let (m, med, p90, sd) = (st.mean, st.median_abs, st.p90_abs, st.std);
            s.push_str(&format!("| {} | {m:+.3} | {med:.3} | {p90:.3} | {sd:.3} |\n", st.name));
        }
    }
    s.push_str(&format!(
        "\nVertical IoU of the matched pairs: median {:.3}, 10th percentile {:.3}.\n\n",
        e.vertical_iou_median, e.vertical_iou_p10
    ));
    s.push_str(&format!(
        "**Oracle APs, {}** (AP R40, {}, IoU {}; the matched detections' parameters replaced by the ground \
         truth's, everything else as predicted)\n\n| replaced | BEV | 3D |\n|---|---:|---:|\n",
        e.class, d.difficulty, d.iou
    ));
    for r in &d.oracles {
        s.push_str(&format!("| {} | {:.2} | {:.2} |\n", r.oracles, r.bev_r40, r.box3d_r40));
    }
    s.push('\n');
    s
}

#[cfg(test)]
mod tests {
    use nalgebra::{Point3, Vector3};

    use super::*;
    use crate::object::EvalObject;

    fn obj(class: &str, b: Box3, score: f64) -> EvalObject {
        EvalObject {
            class_name: class.into(),
            truncation: 0.0,
            occlusion: 0,
            alpha: 0.0,
            bbox2d: None,
            box3: Some(b),
            score,
        }
    }

    fn car(x: f64, y: f64, z: f64, l: f64, h: f64, yaw: f64) -> Box3 {
        Box3 { center: Point3::new(x, y, z), size: Vector3::new(l, 1.6, h), yaw }
    }

    fn frame(gt: Vec<Box3>, dt: Vec<(Box3, f64)>) -> EvalFrame {
        EvalFrame {
            id: "0".into(),
            gt: gt.into_iter().map(|b| obj("Car", b, 0.0)).collect(),
            dt: dt.into_iter().map(|(b, s)| obj("Car", b, s)).collect(),
            groups: Vec::new(),
        }
    }

    #[test]
    fn matching_is_one_to_one_nearest_first_and_respects_score_and_distance() {
        let g0 = car(0.0, 20.0, 0.0, 4.0, 1.5, 0.0);
        let g1 = car(3.0, 20.0, 0.0, 4.0, 1.5, 0.0);
        let f = frame(
            vec![g0, g1],
            vec![
                (car(0.2, 20.0, 0.0, 4.0, 1.5, 0.0), 0.9), // nearest to g0
                (car(0.4, 20.0, 0.0, 4.0, 1.5, 0.0), 0.9), // also near g0 only: left over
                (car(3.0, 20.1, 0.0, 4.0, 1.5, 0.0), 0.2), // near g1 but below the score
                (car(9.0, 20.0, 0.0, 4.0, 1.5, 0.0), 0.9), // too far from both
            ],
        );
        let pairs = match_detections(&[f], &MatchSpec::new("car"));
        assert_eq!(pairs, vec![Pair { frame: 0, gt: 0, dt: 0 }]);
    }

    #[test]
    fn errors_split_along_and_across_the_ray_and_measure_the_vertical_extent() {
        // A car straight ahead (+y is forward): a detection 0.3 m too far, 0.1 m to the right, 0.05 m too high,
        // 0.2 m too short, heading flipped.
        let g = car(0.0, 20.0, -1.0, 4.0, 1.5, 0.0);
        let d = car(0.1, 20.3, -0.95, 3.8, 1.5, std::f64::consts::PI);
        let f = frame(vec![g], vec![(d, 0.9)]);
        let spec = MatchSpec::new("Car");
        let pairs = match_detections(std::slice::from_ref(&f), &spec);
        let e = box_errors(&[f], &spec, &pairs);
        let get = |n: &str| e.stats.iter().find(|s| s.name == n).unwrap().mean;
        assert_eq!(e.matched, 1);
        assert!((get("along the ray") - 0.3).abs() < 1e-9);
        // Across: the ray points along +y, so "across" is -x (to the left positive): +0.1 m to the right = -0.1.
        assert!((get("across the ray") + 0.1).abs() < 1e-9);
        assert!((get("bottom") - 0.05).abs() < 1e-9 && (get("top") - 0.05).abs() < 1e-9);
        assert!((get("length") + 0.2).abs() < 1e-9);
        assert!(get("yaw (mod pi)").abs() < 1e-9);
        assert!((get("heading flip") - 1.0).abs() < 1e-12);
        // Overlap 1.45 of union 1.55.
        assert!((e.vertical_iou_median - 1.45 / 1.55).abs() < 1e-9);
        // One pair: no spread.
        assert!(e.stats.iter().all(|s| s.std == 0.0));
    }

    #[test]
    fn the_spread_of_the_errors_is_the_sample_std() {
        // Three cars straight ahead, detected 0, 0.1 and 0.35 m too far: mean 0.15, sample std 0.18028.
        let gts: Vec<Box3> = (0..3).map(|i| car(10.0 * f64::from(i), 20.0, -1.0, 4.0, 1.5, 0.0)).collect();
        let shift = [0.0, 0.1, 0.35];
        let f = frame(
            gts.clone(),
            gts.iter().zip(shift).map(|(g, s)| (car(g.center.x, 20.0 + s, -1.0, 4.0, 1.5, 0.0), 0.9)).collect(),
        );
        let spec = MatchSpec::new("Car");
        let pairs = match_detections(std::slice::from_ref(&f), &spec);
        let e = box_errors(&[f], &spec, &pairs);
        assert_eq!(e.matched, 3);
        // Along each car's own ray (the cars to the side see the shift partly across it).
        let along: Vec<f64> = gts.iter().zip(shift).map(|(g, s)| s * g.center.y / g.bev_distance()).collect();
        let mean = along.iter().sum::<f64>() / 3.0;
        let std = (along.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / 2.0).sqrt();
        let st = e.stats.iter().find(|s| s.name == "along the ray").unwrap();
        assert!((st.mean - mean).abs() < 1e-9 && (st.std - std).abs() < 1e-9, "{st:?} vs {mean} {std}");
        assert!(st.std > 0.1);
    }

    #[test]
    fn range_oracle_removes_the_error_along_the_ray_and_keeps_the_rest() {
        // A car ahead and to the left, at 45 degrees: a detection 0.4 m too far along the ray, 0.1 m across it.
        let g = car(10.0, 10.0, -1.0, 4.0, 1.5, 0.3);
        let (u, v) = (std::f64::consts::FRAC_1_SQRT_2, std::f64::consts::FRAC_1_SQRT_2);
        let d = car(10.0 + 0.4 * u - 0.1 * v, 10.0 + 0.4 * v + 0.1 * u, -0.9, 3.7, 1.4, 0.5);
        let mut m = d;
        apply(Oracle::Range, &g, &mut m);
        let e = pair_errors(&g, &m);
        assert!(e[1].abs() < 1e-12, "along the ray: {}", e[1]);
        assert!((e[0] - pair_errors(&g, &d)[0]).abs() < 1e-12 && (e[0] - 0.1).abs() < 1e-12, "across: {}", e[0]);
        assert_eq!((m.center.z, m.size, m.yaw), (d.center.z, d.size, d.yaw));
    }

    #[test]
    fn quantiles_interpolate_like_numpy() {
        let v = [1.0, 2.0, 3.0, 4.0];
        assert!((quantile(&v, 0.5) - 2.5).abs() < 1e-12);
        assert!((quantile(&v, 0.9) - 3.7).abs() < 1e-12);
        assert!(quantile(&[], 0.5).is_nan());
    }

    #[test]
    fn length_oracle_keeps_the_near_face_and_vertical_oracle_copies_the_extent() {
        // Car ahead along +y with heading +y (yaw pi/2): the near face is the one at smaller y.
        let half_pi = std::f64::consts::FRAC_PI_2;
        let g = car(0.0, 20.0, -1.0, 4.6, 1.5, half_pi);
        let d = car(0.0, 19.8, -0.9, 4.0, 1.4, half_pi);
        let mut m = d;
        apply(Oracle::Length, &g, &mut m);
        let near = |b: &Box3| b.center.y - 0.5 * b.size.x;
        assert!((near(&m) - near(&d)).abs() < 1e-9, "near face moved: {} -> {}", near(&d), near(&m));
        assert!((m.size.x - 4.6).abs() < 1e-12);
        // The same with the heading reversed (yaw -pi/2): the near face still stays.
        let mut r = Box3 { yaw: -half_pi, ..d };
        apply(Oracle::Length, &g, &mut r);
        assert!((near(&r) - near(&d)).abs() < 1e-9);
        let mut v = d;
        apply(Oracle::Vertical, &g, &mut v);
        assert_eq!((v.center.z, v.size.z), (g.center.z, g.size.z));
        assert_eq!((v.center.x, v.center.y, v.size.x), (d.center.x, d.center.y, d.size.x));
        // The yaw oracle turns the footprint but keeps which end is the front.
        let mut y = Box3 { yaw: half_pi + std::f64::consts::PI + 0.1, ..d };
        apply(Oracle::Yaw, &g, &mut y);
        assert!((wrap_angle(y.yaw - (-half_pi))).abs() < 1e-9, "{}", y.yaw);
    }

    #[test]
    fn oracles_raise_exactly_the_ap_their_parameter_costs() {
        // Forty cars, each detected with the right footprint but 0.4 m too high: 3D IoU about 0.58 < 0.7, BEV IoU
        // 1. Forty, because the devkit samples at most one recall point per ground-truth box: R40 is then 39/40.
        let mut frames = Vec::new();
        for f in 0..4 {
            let mut gt = Vec::new();
            let mut dt = Vec::new();
            for k in 0..10 {
                let x = -30.0 + 6.0 * f64::from(k);
                gt.push(car(x, 25.0, -1.0, 4.0, 1.5, 0.3));
                dt.push((car(x, 25.0, -0.6, 4.0, 1.5, 0.3), 0.5 + 0.01 * f64::from(k) + 0.1 * f64::from(f)));
            }
            frames.push(frame(gt, dt));
        }
        let class = ClassSpec::kitti("Car");
        let d = diagnose(&frames, &class, Difficulty::All, &MatchSpec::new("Car")).unwrap();
        let row = |name: &str| d.oracles.iter().find(|r| r.oracles == name).unwrap().clone();
        let base = row("as predicted");
        assert!(base.bev_r40 > 97.0 && base.box3d_r40 < 1e-9, "{base:?}");
        let v = row(Oracle::Vertical.name());
        assert!((v.box3d_r40 - base.bev_r40).abs() < 1e-9 && (v.bev_r40 - base.bev_r40).abs() < 1e-9, "{v:?}");
        // The length oracle leaves these (already right) boxes alone.
        assert!(row(Oracle::Length.name()).box3d_r40 < 1e-9);
        assert_eq!(d.errors.matched, 40);
    }
}
