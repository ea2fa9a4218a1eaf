//! Training-time augmentation as an ordered list from the config (OpenPCDet's `DataAugmentor` and the point
//! processors): GT-database sampling, external steps (the 3D-VField seam), world flip / rotation / scaling, range
//! filter, point shuffle. Every step draws from one seeded generator per sample.

mod external;
mod gt_sampling;
mod object;
mod vfield;
mod world;

use std::sync::Arc;

use vfield_geom::rng::SplitMix64;

use crate::config::AugmentStep;
use crate::data::Sample;
use crate::model::voxel::PillarGrid;

pub use external::SceneAugment;
pub use gt_sampling::{DbObject, GtDatabase};
pub use object::ObjectDeformation;
pub use vfield::{VfieldAugment, object_policy};
pub use vfield_bank::ObjectPolicy;
pub use world::{flip, range_filter, rotate, scale};

use gt_sampling::gt_sample;

/// Errors of the augmentation pipeline.
#[derive(Debug, thiserror::Error)]
pub enum AugmentError {
    /// The configuration names a step the caller did not supply, or orders steps impossibly.
    #[error("augmentation config: {0}")]
    Config(String),
    /// A deformation failed on an object.
    #[error("augmentation step `{step}` on frame {frame}, object {object}: {source}")]
    Step {
        /// Step name.
        step: String,
        /// Frame id.
        frame: String,
        /// Object index.
        object: usize,
        /// The cause.
        source: vfield_geom::DeformError,
    },
    /// The field bank of a `vfield` step: loading it, or applying it to a frame.
    #[error("augmentation step `vfield`{}: {source}", frame.as_ref().map(|f| format!(" on frame {f}")).unwrap_or_default())]
    Bank {
        /// The frame, when applying.
        frame: Option<String>,
        /// The cause.
        source: vfield_bank::BankError,
    },
    /// A step supplied from outside this crate failed (a cached adversarial example that does not fit its frame).
    #[error("augmentation step `{step}` on frame {frame}: {source}")]
    Failed {
        /// Step name.
        step: String,
        /// Frame id.
        frame: String,
        /// The step's own error.
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

/// A step ready to run.
#[derive(Debug, Clone)]
enum Step {
    Builtin(AugmentStep),
    External(Arc<dyn SceneAugment>),
    /// A step of the config built into a [`SceneAugment`] here (`vfield`, `sn`) or matched to a registered one
    /// (`adversarial`): named by its config kind.
    Object(Arc<dyn SceneAugment>),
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
                AugmentStep::Vfield { bank, fraction } => {
                    steps.push(Step::Object(Arc::new(VfieldAugment::load(bank, class_names, *fraction)?)));
                }
                AugmentStep::Sn { class, delta } => {
                    let Some(c) = class_names.iter().position(|n| n == class) else {
                        return Err(AugmentError::Config(format!(
                            "sn: class `{class}` is not a detected class ({class_names:?})"
                        )));
                    };
                    if delta.iter().any(|d| !d.is_finite()) {
                        return Err(AugmentError::Config(format!("sn: delta {delta:?} is not finite")));
                    }
                    steps.push(Step::Object(Arc::new(ObjectDeformation {
                        name: "sn".into(),
                        deformation: Box::new(vfield_geom::SnResize { delta: *delta }),
                        choice: ObjectPolicy::All,
                        classes: vec![c],
                        origin: nalgebra::Point3::origin(),
                    })));
                }
                AugmentStep::Adversarial { method, .. } => {
                    let name = format!("adversarial:{method}");
                    let Some(k) = externals.iter().position(|e| e.name() == name) else {
                        return Err(AugmentError::Config(format!(
                            "the `adversarial` step (method `{method}`) needs its cache of adversarial examples, \
                             prepared against the detector it names: `vfield train` prepares it (vfield-core's \
                             `adversarial::prepare`), a Rust caller registers it as the external `{name}`"
                        )));
                    };
                    if steps.iter().any(|s| matches!(s, Step::Builtin(AugmentStep::GtSampling { .. }))) || seen_global {
                        return Err(AugmentError::Config(
                            "the `adversarial` step must come before gt_sampling and the global transforms: its \
                             examples are of the frame as loaded"
                                .into(),
                        ));
                    }
                    used[k] = true;
                    steps.push(Step::Object(externals[k].clone()));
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
                Step::Object(e) => e.name().to_string(),
                Step::Builtin(b) => match b {
                    AugmentStep::GtSampling { .. } => "gt_sampling".into(),
                    AugmentStep::External { name } => format!("external:{name}"),
                    AugmentStep::Vfield { .. } => "vfield".into(),
                    AugmentStep::Sn { .. } => "sn".into(),
                    AugmentStep::Adversarial { method, .. } => format!("adversarial:{method}"),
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
                Step::External(e) | Step::Object(e) => e.apply(sample, &mut rng)?,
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
            AugmentStep::External { .. }
            | AugmentStep::Vfield { .. }
            | AugmentStep::Sn { .. }
            | AugmentStep::Adversarial { .. } => {}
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Config, SampleGroup};
    use nalgebra::Point3;
    use vfield_geom::Box3;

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
            choice: ObjectPolicy::All,
            classes: vec![],
            origin: Point3::origin(),
        });
        assert!(Augmentor::new(&bad, grid(), &["Car".to_string()], None, vec![ext.clone()]).is_err());
        // Unnamed externals go before the global transforms.
        let aug = Augmentor::new(&cfg.augment, grid(), &["Car".to_string()], Some(db), vec![ext]).unwrap();
        let names = aug.step_names();
        assert_eq!(names[..3], ["gt_sampling".to_string(), "external:sn".to_string(), "world_flip".to_string()]);
    }

    /// A 24 x 24 m patch of ground around `(x, y)`, height `z` there and tilted by `slope` along x.
    fn ground_patch(x: f32, y: f32, z: f32, slope: f32) -> Vec<[f32; 4]> {
        (0..3600)
            .map(|k| {
                let (dx, dy) = ((k / 60) as f32 * 0.4 - 12.0, (k % 60) as f32 * 0.4 - 12.0);
                [x + dx, y + dy, z + slope * dx, 0.1]
            })
            .collect()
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
            choice: ObjectPolicy::One,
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
