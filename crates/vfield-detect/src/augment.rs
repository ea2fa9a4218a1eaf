//! Training-time augmentation as an ordered list from the config (OpenPCDet's `DataAugmentor` and the point
//! processors): GT-database sampling, external deformations (the 3D-VField seam), world flip / rotation / scaling,
//! range filter, point shuffle. Every step draws from one seeded generator per sample.

use std::fmt::Debug;
use std::sync::Arc;

use nalgebra::Point3;
use vfield_geom::rng::SplitMix64;
use vfield_geom::{Box3, DeformContext, Deformation};

use crate::config::{AugmentStep, SampleGroup};
use crate::voxel::PillarGrid;

/// One training sample: points and the objects of the configured classes, LiDAR frame.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Sample {
    /// Frame id.
    pub id: String,
    /// `[x, y, z, intensity]`.
    pub points: Vec<[f32; 4]>,
    /// Object boxes.
    pub boxes: Vec<Box3>,
    /// Class index of each box.
    pub classes: Vec<usize>,
}

/// Errors of the augmentation pipeline.
#[derive(Debug, thiserror::Error)]
pub enum AugmentError {
    /// The configuration names a step the caller did not supply, or orders steps impossibly.
    #[error("augmentation config: {0}")]
    Config(String),
    /// A deformation failed on an object.
    #[error("augmentation step `{step}` on frame {frame}, object {object}: {message}")]
    Step {
        /// Step name.
        step: String,
        /// Frame id.
        frame: String,
        /// Object index.
        object: usize,
        /// The cause.
        message: String,
    },
}

/// A scene-level augmentation supplied from outside this crate (the field augmentation of 3D-VField plugs in
/// here). It runs in the sensor frame: before the world flip / rotation / scaling.
pub trait SceneAugment: Debug + Send + Sync {
    /// The name the config's `external` step refers to.
    fn name(&self) -> &str;
    /// Changes the sample in place.
    ///
    /// # Errors
    /// [`AugmentError::Step`] when it cannot be applied.
    fn apply(&self, sample: &mut Sample, rng: &mut SplitMix64) -> Result<(), AugmentError>;
}

/// Which objects of a scene an [`ObjectDeformation`] deforms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ObjectChoice {
    /// One object picked at random (the paper's best setting, supp. Table 8).
    One,
    /// Each object with this probability.
    Fraction(f64),
    /// Every object.
    All,
}

/// Any [`vfield_geom::Deformation`] (a learned field, SN resizing, point noise) as a scene step.
#[derive(Debug)]
pub struct ObjectDeformation {
    /// The name the config refers to.
    pub name: String,
    /// The deformation.
    pub deformation: Box<dyn Deformation>,
    /// Which objects.
    pub choice: ObjectChoice,
    /// Only objects of these class indices (empty: all).
    pub classes: Vec<usize>,
    /// Sensor origin (the rays the points slide along).
    pub origin: Point3<f64>,
}

impl SceneAugment for ObjectDeformation {
    fn name(&self) -> &str {
        &self.name
    }

    fn apply(&self, sample: &mut Sample, rng: &mut SplitMix64) -> Result<(), AugmentError> {
        let eligible: Vec<usize> = (0..sample.boxes.len())
            .filter(|&i| self.classes.is_empty() || self.classes.contains(&sample.classes[i]))
            .collect();
        let chosen: Vec<usize> = match self.choice {
            ObjectChoice::One if eligible.is_empty() => Vec::new(),
            ObjectChoice::One => vec![eligible[rng.below(eligible.len())]],
            ObjectChoice::Fraction(f) => eligible.into_iter().filter(|_| rng.next_f64() < f).collect(),
            ObjectChoice::All => eligible,
        };
        for i in chosen {
            let mut ctx = DeformContext { origin: self.origin, rng: &mut *rng };
            let mut b = sample.boxes[i];
            self.deformation.apply(&mut sample.points, &mut b, &mut ctx).map_err(|e| AugmentError::Step {
                step: self.name.clone(),
                frame: sample.id.clone(),
                object: i,
                message: e.to_string(),
            })?;
            sample.boxes[i] = b;
        }
        Ok(())
    }
}

/// One object of the GT database: its box and the points inside it, where they were in their own scene.
#[derive(Debug, Clone, PartialEq)]
pub struct DbObject {
    /// Source frame id.
    pub frame: String,
    /// Class index.
    pub class: usize,
    /// The box.
    pub box3: Box3,
    /// Its points.
    pub points: Vec<[f32; 4]>,
}

/// The GT database (OpenPCDet `gt_database`), built from the training samples.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct GtDatabase {
    /// All objects.
    pub objects: Vec<DbObject>,
}

impl GtDatabase {
    /// Collects every object of `samples` with its points (boundary included).
    #[must_use]
    pub fn build(samples: &[Sample]) -> Self {
        let mut objects = Vec::new();
        for s in samples {
            let inside = vfield_geom::points_in_boxes(&s.points, &s.boxes, 0.0);
            for (k, idx) in inside.into_iter().enumerate() {
                objects.push(DbObject {
                    frame: s.id.clone(),
                    class: s.classes[k],
                    box3: s.boxes[k],
                    points: idx.iter().map(|&i| s.points[i as usize]).collect(),
                });
            }
        }
        Self { objects }
    }
}

/// A step ready to run.
#[derive(Debug, Clone)]
enum Step {
    Builtin(AugmentStep),
    External(Arc<dyn SceneAugment>),
}

/// The ordered augmentation pipeline.
#[derive(Debug, Clone)]
pub struct Augmentor {
    steps: Vec<Step>,
    grid: PillarGrid,
    class_names: Vec<String>,
    db: Option<Arc<GtDatabase>>,
}

fn is_global(s: &AugmentStep) -> bool {
    matches!(s, AugmentStep::WorldFlip { .. } | AugmentStep::WorldRotation { .. } | AugmentStep::WorldScaling { .. })
}

impl Augmentor {
    /// Builds the pipeline. `externals` are matched by name to the config's `external` steps; an external the
    /// config does not name is inserted just before the first global transform (after GT sampling), so a caller
    /// can add the field augmentation without editing the config.
    ///
    /// # Errors
    /// [`AugmentError::Config`] for an unknown external name, an external after a global transform, GT sampling
    /// without a database, a class name the model does not detect, or an unknown flip axis.
    pub fn new(
        config: &[AugmentStep],
        grid: PillarGrid,
        class_names: &[String],
        db: Option<Arc<GtDatabase>>,
        externals: Vec<Arc<dyn SceneAugment>>,
    ) -> Result<Self, AugmentError> {
        let mut steps = Vec::new();
        let mut used = vec![false; externals.len()];
        let mut seen_global = false;
        for s in config {
            match s {
                AugmentStep::External { name } => {
                    let Some(k) = externals.iter().position(|e| e.name() == name) else {
                        return Err(AugmentError::Config(format!("external step `{name}` is not registered")));
                    };
                    if seen_global {
                        return Err(AugmentError::Config(format!(
                            "external step `{name}` must come before the world flip / rotation / scaling"
                        )));
                    }
                    used[k] = true;
                    steps.push(Step::External(externals[k].clone()));
                }
                AugmentStep::GtSampling { groups, .. } => {
                    if db.is_none() {
                        return Err(AugmentError::Config("gt_sampling needs a GT database (none was built)".into()));
                    }
                    for g in groups {
                        if !class_names.contains(&g.class_name) {
                            return Err(AugmentError::Config(format!(
                                "gt_sampling group `{}` is not a detected class ({class_names:?})",
                                g.class_name
                            )));
                        }
                    }
                    steps.push(Step::Builtin(s.clone()));
                }
                AugmentStep::WorldFlip { axes } => {
                    if let Some(a) = axes.iter().find(|a| a.as_str() != "x" && a.as_str() != "y") {
                        return Err(AugmentError::Config(format!("world_flip axis `{a}` (use \"x\" or \"y\")")));
                    }
                    seen_global = true;
                    steps.push(Step::Builtin(s.clone()));
                }
                other => {
                    seen_global |= is_global(other);
                    steps.push(Step::Builtin(other.clone()));
                }
            }
        }
        let at = steps.iter().position(|s| matches!(s, Step::Builtin(b) if is_global(b))).unwrap_or(steps.len());
        let extra: Vec<Step> =
            externals.iter().zip(&used).filter(|(_, u)| !**u).map(|(e, _)| Step::External(e.clone())).collect();
        steps.splice(at..at, extra);
        Ok(Self { steps, grid, class_names: class_names.to_vec(), db })
    }

    /// Names of the steps in order (for logs and the run directory).
    #[must_use]
    pub fn step_names(&self) -> Vec<String> {
        self.steps
            .iter()
            .map(|s| match s {
                Step::External(e) => format!("external:{}", e.name()),
                Step::Builtin(b) => match b {
                    AugmentStep::GtSampling { .. } => "gt_sampling".into(),
                    AugmentStep::External { name } => format!("external:{name}"),
                    AugmentStep::WorldFlip { .. } => "world_flip".into(),
                    AugmentStep::WorldRotation { .. } => "world_rotation".into(),
                    AugmentStep::WorldScaling { .. } => "world_scaling".into(),
                    AugmentStep::PointShuffle => "point_shuffle".into(),
                    AugmentStep::RangeFilter => "range_filter".into(),
                },
            })
            .collect()
    }

    /// Runs every step on `sample` with a generator seeded by `seed`.
    ///
    /// # Errors
    /// The first failing step's error.
    pub fn apply(&self, sample: &mut Sample, seed: u64) -> Result<(), AugmentError> {
        let mut rng = SplitMix64::new(seed);
        for s in &self.steps {
            match s {
                Step::External(e) => e.apply(sample, &mut rng)?,
                Step::Builtin(b) => self.builtin(b, sample, &mut rng),
            }
        }
        Ok(())
    }

    fn builtin(&self, step: &AugmentStep, s: &mut Sample, rng: &mut SplitMix64) {
        match step {
            AugmentStep::GtSampling { groups, align_to_ground } => {
                if let Some(db) = &self.db {
                    gt_sample(s, db, groups, &self.class_names, *align_to_ground, rng);
                }
            }
            AugmentStep::External { .. } => {}
            AugmentStep::WorldFlip { axes } => {
                for a in axes {
                    if rng.next_f64() < 0.5 {
                        flip(s, a == "y");
                    }
                }
            }
            AugmentStep::WorldRotation { range_rad } => {
                let t = rng.uniform(range_rad[0], range_rad[1]);
                rotate(s, t);
            }
            AugmentStep::WorldScaling { range } => {
                let k = rng.uniform(range[0], range[1]);
                scale(s, k);
            }
            AugmentStep::PointShuffle => rng.shuffle(&mut s.points),
            AugmentStep::RangeFilter => range_filter(s, &self.grid),
        }
    }
}

/// Mirror about the x axis (`y -> -y`), or about the y axis (`x -> -x`) when `about_y`.
pub fn flip(s: &mut Sample, about_y: bool) {
    for p in &mut s.points {
        if about_y {
            p[0] = -p[0];
        } else {
            p[1] = -p[1];
        }
    }
    for b in &mut s.boxes {
        if about_y {
            b.center.x = -b.center.x;
            b.yaw = vfield_geom::wrap_angle(std::f64::consts::PI - b.yaw);
        } else {
            b.center.y = -b.center.y;
            b.yaw = vfield_geom::wrap_angle(-b.yaw);
        }
    }
}

/// Rotate about +z by `t` radians.
pub fn rotate(s: &mut Sample, t: f64) {
    let (sn, cs) = t.sin_cos();
    let (sf, cf) = (sn as f32, cs as f32);
    for p in &mut s.points {
        let (x, y) = (p[0], p[1]);
        p[0] = cf * x - sf * y;
        p[1] = sf * x + cf * y;
    }
    for b in &mut s.boxes {
        let (x, y) = (b.center.x, b.center.y);
        b.center.x = cs * x - sn * y;
        b.center.y = sn * x + cs * y;
        b.yaw = vfield_geom::wrap_angle(b.yaw + t);
    }
}

/// Scale about the origin by `k`.
pub fn scale(s: &mut Sample, k: f64) {
    let kf = k as f32;
    for p in &mut s.points {
        p[0] *= kf;
        p[1] *= kf;
        p[2] *= kf;
    }
    for b in &mut s.boxes {
        b.center.coords *= k;
        b.size *= k;
    }
}

/// Keep the points inside the voxel range and the boxes with at least one BEV corner inside it
/// (OpenPCDet `mask_boxes_outside_range_numpy`, `min_num_corners = 1`).
pub fn range_filter(s: &mut Sample, grid: &PillarGrid) {
    s.points.retain(|p| grid.cell([p[0], p[1], p[2]]).is_some());
    let r = grid.range_m;
    let keep: Vec<bool> = s
        .boxes
        .iter()
        .map(|b| {
            b.bev_corners()
                .iter()
                .any(|c| c.x >= r[0] as f64 && c.x <= r[3] as f64 && c.y >= r[1] as f64 && c.y <= r[4] as f64)
        })
        .collect();
    let mut k = keep.iter();
    s.boxes.retain(|_| k.next().copied().unwrap_or(false));
    let mut k = keep.iter();
    s.classes.retain(|_| k.next().copied().unwrap_or(false));
}

/// OpenPCDet's `DataBaseSampler`: tops each class up to its group's count with database objects (at their own
/// place, so their rays stay the sensor's), rejecting any that overlap a box in BEV, optionally sets each one down
/// on the scene's ground ([`ground_plane`]), then removes the scene's points inside the sampled boxes and adds the
/// objects' points.
fn gt_sample(
    s: &mut Sample,
    db: &GtDatabase,
    groups: &[SampleGroup],
    class_names: &[String],
    align_to_ground: bool,
    rng: &mut SplitMix64,
) {
    let mut added: Vec<&DbObject> = Vec::new();
    for g in groups {
        let Some(class) = class_names.iter().position(|c| *c == g.class_name) else { continue };
        let have = s.classes.iter().filter(|c| **c == class).count();
        let want = g.count.saturating_sub(have);
        if want == 0 {
            continue;
        }
        let mut pool: Vec<&DbObject> = db
            .objects
            .iter()
            .filter(|o| o.class == class && o.points.len() >= g.min_points && o.frame != s.id)
            .collect();
        // Partial Fisher-Yates: the first `want` of a seeded permutation.
        let take = want.min(pool.len());
        for i in 0..take {
            let j = i + rng.below(pool.len() - i);
            pool.swap(i, j);
        }
        for cand in pool.into_iter().take(take) {
            let clash = s.boxes.iter().chain(added.iter().map(|o| &o.box3)).any(|b| {
                let d = (b.center.x - cand.box3.center.x).hypot(b.center.y - cand.box3.center.y);
                let r = 0.5 * (b.size.x.hypot(b.size.y) + cand.box3.size.x.hypot(cand.box3.size.y));
                d < r && vfield_geom::iou_bev(b, &cand.box3) > 0.0
            });
            if !clash {
                added.push(cand);
            }
        }
    }
    if added.is_empty() {
        return;
    }
    // The vertical shift of each sampled object: its box bottom onto the scene's ground plane under it.
    let plane = if align_to_ground { ground_plane(&s.points, &s.boxes) } else { None };
    let shifts: Vec<f64> = added
        .iter()
        .map(|o| {
            let bottom = o.box3.center.z - 0.5 * o.box3.h();
            plane.map_or(0.0, |g| g.height_at(o.box3.center.x, o.box3.center.y) - bottom)
        })
        .collect();
    let boxes: Vec<Box3> = added
        .iter()
        .zip(&shifts)
        .map(|(o, dz)| {
            let mut b = o.box3;
            b.center.z += dz;
            b
        })
        .collect();
    let hit = vfield_geom::box_index_per_point(&s.points, &boxes, 0.0);
    let mut k = hit.iter();
    s.points.retain(|_| k.next().is_some_and(Option::is_none));
    for ((o, b), dz) in added.iter().zip(boxes).zip(&shifts) {
        let dz = *dz as f32;
        s.points.extend(o.points.iter().map(|p| [p[0], p[1], p[2] + dz, p[3]]));
        s.boxes.push(b);
        s.classes.push(o.class);
    }
}

/// A ground plane `z = c0 + c1 x + c2 y` in the sensor frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundPlane {
    /// `[c0, c1, c2]`.
    pub coefficients: [f64; 3],
}

impl GroundPlane {
    /// The plane's height at `(x, y)`.
    #[must_use]
    pub fn height_at(&self, x: f64, y: f64) -> f64 {
        let [c0, c1, c2] = self.coefficients;
        c0 + c1 * x + c2 * y
    }
}

/// Side of the cells whose lowest points the ground plane is fitted to, metres.
const GROUND_CELL_M: f32 = 1.5;
/// Fewest points a cell needs to take part, and fewest cells for a plane.
const GROUND_CELL_POINTS: u32 = 3;
const GROUND_MIN_CELLS: usize = 10;
/// After the first fit, the cells kept are those from 0.5 m below to this far above the plane, metres.
const GROUND_BAND_M: f64 = 0.05;

/// The scene's ground plane, fitted to the lowest point of each 1.5 m cell (points inside `boxes` left out) by
/// least squares with outlier rejection: the first fit keeps the lowest 20 % of the cells (by residual), the next
/// ones (until the kept set stops changing, at most 20 rounds) those from 0.5 m below to 5 cm above the plane, so
/// kerbs, verges, walls, vegetation and occluded cells do not lift it. The frame-wide counterpart of KITTI's
/// road-plane files (one plane per frame). On the simulator's streets (tilted ground with bumps, camera-view points
/// as training loads them) 97 % of the labelled cars' box bottoms lie within 5.5 cm of it: `cargo run --release -p
/// vfield-detect --example ground_check -- DIR SPLIT FRAMES` (numbers in `docs/METHOD.md`). `None` with fewer than
/// 10 usable cells.
#[must_use]
pub fn ground_plane(points: &[[f32; 4]], boxes: &[Box3]) -> Option<GroundPlane> {
    if points.is_empty() {
        return None;
    }
    let in_box = vfield_geom::box_index_per_point(points, boxes, 0.0);
    let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
    for p in points.iter().filter(|p| p[0].is_finite() && p[1].is_finite() && p[2].is_finite()) {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    if !(lo[0] <= hi[0] && lo[1] <= hi[1]) {
        return None;
    }
    // At most 1024 cells a side: stray far points land in the edge cells instead of growing the grid.
    let cells = |k: usize| (((hi[k] - lo[k]) / GROUND_CELL_M) as usize + 1).min(1024);
    let (nx, ny) = (cells(0), cells(1));
    // Per cell: its lowest point and how many points fell in it.
    let mut lowest: Vec<([f32; 3], u32)> = vec![([0.0, 0.0, f32::INFINITY], 0); nx * ny];
    for (p, inside) in points.iter().zip(&in_box) {
        if inside.is_some() || !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite()) {
            continue;
        }
        let ix = (((p[0] - lo[0]) / GROUND_CELL_M) as usize).min(nx - 1);
        let iy = (((p[1] - lo[1]) / GROUND_CELL_M) as usize).min(ny - 1);
        let c = &mut lowest[iy * nx + ix];
        c.1 += 1;
        if p[2] < c.0[2] {
            c.0 = [p[0], p[1], p[2]];
        }
    }
    let pts: Vec<[f64; 3]> = lowest
        .iter()
        .filter(|c| c.1 >= GROUND_CELL_POINTS)
        .map(|c| [f64::from(c.0[0]), f64::from(c.0[1]), f64::from(c.0[2])])
        .collect();
    if pts.len() < GROUND_MIN_CELLS {
        return None;
    }
    let mut keep = vec![true; pts.len()];
    let mut plane = None;
    for round in 0..20 {
        let Some(fit) = fit_plane(&pts, &keep) else { break };
        plane = Some(fit);
        let residual: Vec<f64> = pts.iter().map(|p| p[2] - fit.height_at(p[0], p[1])).collect();
        // The first round keeps the lowest fifth of the cells (however far the plain fit is from them), the next
        // ones a band around the plane.
        let next: Vec<bool> = if round == 0 {
            let mut r = residual.clone();
            r.sort_by(f64::total_cmp);
            let upper = r[(r.len() * 2) / 10];
            residual.iter().map(|r| *r <= upper).collect()
        } else {
            residual.iter().map(|r| *r < GROUND_BAND_M && *r > -0.5).collect()
        };
        if next == keep || next.iter().filter(|k| **k).count() < GROUND_MIN_CELLS {
            break;
        }
        keep = next;
    }
    plane
}

/// Least-squares plane through the kept points (normal equations); `None` when they are too few or collinear.
fn fit_plane(pts: &[[f64; 3]], keep: &[bool]) -> Option<GroundPlane> {
    let mut ata = nalgebra::Matrix3::<f64>::zeros();
    let mut atb = nalgebra::Vector3::<f64>::zeros();
    let mut n = 0usize;
    for (p, _) in pts.iter().zip(keep).filter(|(_, k)| **k) {
        let a = nalgebra::Vector3::new(1.0, p[0], p[1]);
        ata += a * a.transpose();
        atb += a * p[2];
        n += 1;
    }
    if n < 3 {
        return None;
    }
    let c = ata.lu().solve(&atb)?;
    c.iter().all(|v| v.is_finite()).then_some(GroundPlane { coefficients: [c[0], c[1], c[2]] })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    fn car_points(b: &Box3, n: usize) -> Vec<[f32; 4]> {
        (0..n)
            .map(|i| {
                let t = i as f64 / n as f64;
                let q = Point3::new(b.l() * (t - 0.5) * 0.9, b.w() * 0.45, b.h() * ((t * 7.0).fract() - 0.5) * 0.9);
                let p = b.velo_from_local(&q);
                [p.x as f32, p.y as f32, p.z as f32, 0.3]
            })
            .collect()
    }

    fn scene(id: &str, cars: &[Box3]) -> Sample {
        let mut points = Vec::new();
        for c in cars {
            points.extend(car_points(c, 40));
        }
        points.extend((0..50).map(|i| [5.0 + i as f32 * 0.5, -8.0, -1.7, 0.1]));
        Sample { id: id.into(), points, boxes: cars.to_vec(), classes: vec![0; cars.len()] }
    }

    fn grid() -> PillarGrid {
        PillarGrid::new(&Config::default().model.voxel)
    }

    #[test]
    fn global_transforms_keep_points_in_their_boxes() {
        let mut s = scene("a", &[Box3::new([15.0, 3.0, -0.9], [3.9, 1.6, 1.5], 0.4)]);
        let before = vfield_geom::count_points_in_boxes(&s.points, &s.boxes, 1e-3);
        flip(&mut s, false);
        rotate(&mut s, 0.3);
        scale(&mut s, 1.04);
        flip(&mut s, true);
        let after = vfield_geom::count_points_in_boxes(&s.points, &s.boxes, 1e-3);
        assert_eq!(before, after);
        assert!(s.boxes[0].center.x < 0.0);
    }

    #[test]
    fn same_seed_same_sample_and_order_matters_for_externals() {
        let cfg = Config::default();
        let samples = [
            scene("a", &[Box3::new([15.0, 3.0, -0.9], [3.9, 1.6, 1.5], 0.4)]),
            scene("b", &[Box3::new([25.0, -6.0, -0.9], [4.2, 1.7, 1.5], -1.0)]),
        ];
        let db = Arc::new(GtDatabase::build(&samples));
        assert_eq!(db.objects.len(), 2);
        let aug = Augmentor::new(&cfg.augment, grid(), &["Car".to_string()], Some(db.clone()), Vec::new()).unwrap();
        let mut x = samples[0].clone();
        let mut y = samples[0].clone();
        aug.apply(&mut x, 9).unwrap();
        aug.apply(&mut y, 9).unwrap();
        assert_eq!(x, y);
        // GT sampling brought b's car in.
        assert_eq!(x.boxes.len(), 2);
        // Missing database is an error, not a silent no-op.
        assert!(Augmentor::new(&cfg.augment, grid(), &["Car".to_string()], None, Vec::new()).is_err());
        // An external after a global transform is refused.
        let bad = vec![AugmentStep::WorldScaling { range: [1.0, 1.0] }, AugmentStep::External { name: "sn".into() }];
        let ext: Arc<dyn SceneAugment> = Arc::new(ObjectDeformation {
            name: "sn".into(),
            deformation: Box::new(vfield_geom::SnResize { delta: [0.5, 0.0, 0.0] }),
            choice: ObjectChoice::All,
            classes: vec![],
            origin: Point3::origin(),
        });
        assert!(Augmentor::new(&bad, grid(), &["Car".to_string()], None, vec![ext.clone()]).is_err());
        // Unnamed externals go before the global transforms.
        let aug = Augmentor::new(&cfg.augment, grid(), &["Car".to_string()], Some(db), vec![ext]).unwrap();
        let names = aug.step_names();
        assert_eq!(names[..3], ["gt_sampling".to_string(), "external:sn".to_string(), "world_flip".to_string()]);
    }

    /// A 24 x 24 m ground patch around `(x, y)`, height `z` there and tilted by `slope` along x, with a wall of
    /// taller points and a bush beside it.
    fn ground_patch(x: f32, y: f32, z: f32, slope: f32) -> Vec<[f32; 4]> {
        let mut p = Vec::new();
        for i in 0..60 {
            for j in 0..60 {
                let (dx, dy) = (i as f32 * 0.4 - 12.0, j as f32 * 0.4 - 12.0);
                p.push([x + dx, y + dy, z + slope * dx + 0.01 * ((i * 7 + j * 3) % 5) as f32, 0.1]);
            }
        }
        p.extend((0..400).map(|k| [x + 6.0, y - 8.0 + k as f32 * 0.04, z + 0.3 + (k % 10) as f32 * 0.2, 0.4]));
        p.extend((0..100).map(|k| [x - 5.0 + (k % 5) as f32 * 0.1, y + 6.0, z + 0.4 + (k / 5) as f32 * 0.05, 0.2]));
        p
    }

    #[test]
    fn ground_plane_fits_the_lowest_layer_not_walls_or_cars() {
        let car = Box3::new([20.0, 2.0, -1.23 + 0.75], [4.0, 1.7, 1.5], 0.3);
        let mut points = ground_patch(20.0, 2.0, -1.23, 0.02);
        points.extend(car_points(&car, 300));
        let g = ground_plane(&points, &[car]).unwrap();
        for (x, y) in [(20.0, 2.0), (10.0, -8.0), (30.0, 12.0)] {
            let want = -1.23 + 0.02 * (x - 20.0);
            assert!((g.height_at(x, y) - want).abs() < 0.03, "({x}, {y}): {} vs {want}", g.height_at(x, y));
        }
        assert!(ground_plane(&points[..5], &[]).is_none());
        assert!(ground_plane(&[], &[]).is_none());
    }

    #[test]
    fn gt_sampling_sets_objects_down_on_the_scene_ground() {
        // The database car stands on ground at -1.73 in its frame; the scene's ground there is 0.5 m higher.
        let car = Box3::new([20.0, 2.0, -1.73 + 0.75], [4.0, 1.7, 1.5], 0.3);
        let mut source = scene("src", &[car]);
        source.points.extend(ground_patch(20.0, 2.0, -1.73, 0.0));
        let db = GtDatabase::build(&[source]);
        let target =
            Sample { id: "dst".into(), points: ground_patch(20.0, 2.0, -1.23, 0.01), boxes: vec![], classes: vec![] };
        let group = [SampleGroup { class_name: "Car".into(), count: 1, min_points: 5 }];
        let names = ["Car".to_string()];
        let run = |align: bool| {
            let mut s = target.clone();
            gt_sample(&mut s, &db, &group, &names, align, &mut SplitMix64::new(3));
            s
        };
        let aligned = run(true);
        assert_eq!(aligned.boxes.len(), 1);
        let b = aligned.boxes[0];
        let bottom = b.center.z - 0.5 * b.h();
        assert!((bottom - -1.23).abs() < 0.03, "bottom {bottom}");
        // The object's points moved with the box: all of them are still inside it.
        let inside = vfield_geom::count_points_in_boxes(&aligned.points, &aligned.boxes, 1e-4)[0];
        assert_eq!(inside as usize, db.objects[0].points.len());
        // Off: the object keeps its own height (and floats 0.5 m below the scene's ground here).
        let kept = run(false);
        assert!((kept.boxes[0].center.z - car.center.z).abs() < 1e-12);
        // No ground to fit: the object keeps its own height.
        let mut bare = target.clone();
        bare.points.clear();
        gt_sample(&mut bare, &db, &group, &names, true, &mut SplitMix64::new(3));
        assert!((bare.boxes[0].center.z - car.center.z).abs() < 1e-12);
    }

    #[test]
    fn external_deformation_runs_in_the_sensor_frame() {
        let car = Box3::new([15.0, 3.0, -0.9], [3.9, 1.6, 1.5], 0.0);
        let mut s = scene("a", &[car]);
        let ext: Arc<dyn SceneAugment> = Arc::new(ObjectDeformation {
            name: "sn".into(),
            deformation: Box::new(vfield_geom::SnResize { delta: [1.0, 0.0, 0.0] }),
            choice: ObjectChoice::One,
            classes: vec![],
            origin: Point3::origin(),
        });
        let steps = [AugmentStep::External { name: "sn".into() }];
        let aug = Augmentor::new(&steps, grid(), &["Car".to_string()], None, vec![ext]).unwrap();
        let n = s.points.len();
        aug.apply(&mut s, 1).unwrap();
        assert_eq!(s.points.len(), n);
        assert!((s.boxes[0].l() - 4.9).abs() < 1e-9);
    }

    #[test]
    fn range_filter_drops_outside_points_and_boxes() {
        let mut s = scene(
            "a",
            &[Box3::new([15.0, 3.0, -0.9], [3.9, 1.6, 1.5], 0.0), Box3::new([-10.0, 0.0, -0.9], [3.9, 1.6, 1.5], 0.0)],
        );
        s.points.push([-5.0, 0.0, 0.0, 0.0]);
        range_filter(&mut s, &grid());
        assert_eq!(s.boxes.len(), 1);
        assert_eq!(s.classes.len(), 1);
        assert!(s.points.iter().all(|p| p[0] >= 0.0));
    }
}
