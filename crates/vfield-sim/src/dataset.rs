//! Whole datasets: frames rendered in parallel (rayon) and written through crashd-io in the KITTI layout (and, for
//! `crashd`, the native CrashD layout too); named size profiles; the generator as a `crashd_io::FrameSource`.
//! Details: docs/SIM.md, "Module notes", `dataset`.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use crashd_io::crashd::{CarKind, CrashdCar, CrashdCategory, CrashdWriter, Intensity};
use crashd_io::{Calib, CameraRig, Frame, FrameMeta, FrameSource, IoError, Object};
use rayon::prelude::*;

use crate::calib::{IMAGE_SIZE, KittiCalib};
use crate::damage::{DamageKind, Severity};
use crate::label::{self, ObjectLabel};
use crate::noise;
use crate::render::{self, Scan};
use crate::scene::{self, CrashCategory, ObjectClass, Scene, StreetConfig};
use crate::sensor::Sensor;

/// Errors of the dataset writers.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A file could not be written (the error names it).
    #[error(transparent)]
    Io(#[from] IoError),
    /// The calibration constants did not give a camera rig.
    #[error("the built-in KITTI calibration is singular")]
    Calibration,
    /// An option is out of range.
    #[error("invalid option: {0}")]
    Options(String),
}

/// Which dataset to render.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DatasetKind {
    /// KITTI-like street scenes.
    Kitti,
    /// CrashD-like lots: damaged scenes with their clean twins.
    Crashd,
}

/// Named sizes.
///
/// | profile | kitti | crashd (both layouts) |
/// |---|---|---|
/// | `smoke` (CI tests) | 4 frames (2 train, 2 val), 7 MB | 12 scenes (one per class) = 24 frames, 60 MB |
/// | `quick` (the benchmark's default run) | 400 frames (200 / 200), 740 MB | 120 scenes (10 per class) = 240 frames, 700 MB |
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Profile {
    /// Tiny, seconds: for tests.
    Smoke,
    /// A few hundred frames: the embedded default of the benchmark.
    Quick,
}

impl Profile {
    /// Frames (kitti) or scenes (crashd) of this profile.
    #[must_use]
    pub fn frames(self, kind: DatasetKind) -> usize {
        match (self, kind) {
            (Self::Smoke, DatasetKind::Kitti) => 4,
            (Self::Smoke, DatasetKind::Crashd) => 12,
            (Self::Quick, DatasetKind::Kitti) => 400,
            (Self::Quick, DatasetKind::Crashd) => 120,
        }
    }

    /// Parses `smoke` / `quick`.
    #[must_use]
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "smoke" => Some(Self::Smoke),
            "quick" => Some(Self::Quick),
            _ => None,
        }
    }
}

/// What to render.
#[derive(Debug, Clone, PartialEq)]
pub struct SimOptions {
    /// Dataset kind.
    pub kind: DatasetKind,
    /// Frames (kitti) or damaged scenes, each with a clean twin (crashd).
    pub frames: usize,
    /// Master seed: the same seed gives the same bytes.
    pub seed: u64,
    /// Output folder.
    pub out: PathBuf,
    /// Street-scene knobs (kitti).
    pub street: StreetConfig,
    /// Worker threads; `None`: rayon's global pool (all cores, or `RAYON_NUM_THREADS`).
    pub threads: Option<usize>,
}

impl SimOptions {
    /// Options of a profile.
    #[must_use]
    pub fn from_profile(kind: DatasetKind, profile: Profile, seed: u64, out: &Path) -> Self {
        Self {
            kind,
            frames: profile.frames(kind),
            seed,
            out: out.to_path_buf(),
            street: StreetConfig::default(),
            threads: None,
        }
    }
}

/// What a run wrote.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SimSummary {
    /// Frames written (crashd: damaged + clean).
    pub frames: usize,
    /// Points written.
    pub points: usize,
    /// Labelled objects (not DontCare).
    pub objects: usize,
    /// Objects written as DontCare (in the image, no LiDAR point).
    pub dont_care: usize,
}

/// One rendered frame.
#[derive(Debug, Clone)]
pub struct SimFrame {
    /// `[x, y, z, intensity]`.
    pub points: Vec<[f32; 4]>,
    /// Ground truth of every scene object.
    pub labels: Vec<ObjectLabel>,
    /// The scene (meshes, objects with car model and damage).
    pub scene: Scene,
    /// The raw render (ring, column, instance per point).
    pub scan: Scan,
}

/// The sensor of a dataset (its per-beam dropout is drawn from the master seed: one physical sensor).
#[must_use]
pub fn dataset_sensor(seed: u64) -> Sensor {
    Sensor::kitti_hdl64(noise::mix(seed, noise::salt("sensor")))
}

fn rig() -> Result<CameraRig, SimError> {
    KittiCalib::kitti().rig().ok_or(SimError::Calibration)
}

/// The calibration every frame is written with, as crashd-io's type.
///
/// # Errors
/// [`SimError::Calibration`] if the constants were singular (they are not).
pub fn crashd_calib() -> Result<Calib, SimError> {
    let k = KittiCalib::kitti();
    Calib::new(k.p, k.rect_from_cam, k.cam_from_velo, Some(k.velo_from_imu)).map_err(|_| SimError::Calibration)
}

fn render_scene(scene: Scene, sensor: &Sensor, scan_seed: u64, rig: &CameraRig) -> SimFrame {
    let scan = render::scan(&scene.world, sensor, scan_seed);
    let labels = label::label_objects(&scene, &scan, sensor, rig, IMAGE_SIZE);
    SimFrame { points: scan.points.clone(), labels, scene, scan }
}

/// Renders street frame `index` of the dataset with master `seed`.
///
/// # Errors
/// [`SimError::Calibration`] only.
pub fn render_kitti_frame(seed: u64, index: usize, street: &StreetConfig) -> Result<SimFrame, SimError> {
    let frame_seed = noise::mix(seed, index as u64);
    let sensor = dataset_sensor(seed);
    let scene = scene::street_scene(frame_seed, street);
    Ok(render_scene(scene, &sensor, noise::mix(frame_seed, noise::salt("scan")), &rig()?))
}

/// The category of CrashD scene `index` (round robin over the 12 classes).
#[must_use]
pub fn crash_category(index: usize) -> CrashCategory {
    let all = CrashCategory::all();
    all[index % all.len()]
}

/// Renders CrashD scene `index`: `(damaged, clean twin)`, same cars, places and sensor randomness.
///
/// # Errors
/// [`SimError::Calibration`] only.
pub fn render_crash_pair(seed: u64, index: usize) -> Result<(SimFrame, SimFrame), SimError> {
    let frame_seed = noise::mix(seed, index as u64);
    let sensor = dataset_sensor(seed);
    let pair = scene::crash_pair(frame_seed, crash_category(index));
    let scan_seed = noise::mix(frame_seed, noise::salt("scan"));
    let rig = rig()?;
    Ok((render_scene(pair.damaged, &sensor, scan_seed, &rig), render_scene(pair.clean, &sensor, scan_seed, &rig)))
}

/// The CrashD class folder of a category (the numbering: docs/SIM.md, "Module notes", `dataset`).
#[must_use]
pub fn crashd_category(c: &CrashCategory) -> CrashdCategory {
    let car = if c.rare { CarKind::Rare } else { CarKind::Normal };
    let (damage, base) = match c.kind {
        DamageKind::Linear => (crashd_io::crashd::Damage::Linear, 0),
        DamageKind::TBone => (crashd_io::crashd::Damage::TBone, 3),
    };
    let (intensity, unit) = match c.severity {
        Severity::Hard => (Intensity::Hard, 1),
        Severity::Moderate => (Intensity::Moderate, 2),
        Severity::Light => (Intensity::Light, 3),
    };
    let tens = if c.rare { 20 } else { 10 };
    CrashdCategory::damaged(tens + base + unit, car, damage, intensity)
}

fn r2(x: f64) -> f64 {
    let r = (x * 100.0).round() / 100.0;
    // No "-0" in the files.
    if r == 0.0 { 0.0 } else { r }
}

/// The KITTI label objects of a frame, rounded to the two decimals KITTI writes (the LiDAR box is recomputed
/// from the rounded camera box, so it equals what a reader gets back). Objects outside the image are left out
/// unless `keep_outside_image` (then with truncation 1 and an empty 2D box); objects in the image without a
/// LiDAR point become DontCare.
#[must_use]
pub fn kitti_objects(labels: &[ObjectLabel], rig: &CameraRig, keep_outside_image: bool) -> Vec<Object> {
    let mut out = Vec::with_capacity(labels.len());
    for l in labels {
        if l.bbox2d.is_none() && !keep_outside_image {
            continue;
        }
        let bbox = l.bbox2d.unwrap_or([0.0; 4]).map(r2);
        if l.points == 0 {
            if l.bbox2d.is_some() {
                out.push(Object::dont_care(bbox));
            }
            continue;
        }
        let mut camera_box = l.camera_box;
        camera_box.location = camera_box.location.map(r2);
        camera_box.dims_hwl = camera_box.dims_hwl.map(r2);
        camera_box.rotation_y = r2(camera_box.rotation_y);
        out.push(Object {
            class_name: l.class.kitti_name().to_string(),
            truncation: r2(l.truncation),
            occlusion: i32::from(l.occlusion),
            alpha: r2(l.alpha),
            bbox2d: bbox,
            camera_box,
            box3: Some(rig.velo_from_camera_box(&camera_box)),
            score: None,
        });
    }
    out
}

fn write_kitti_frame(
    root: &Path,
    id: &str,
    points: &[[f32; 4]],
    objects: &[Object],
    calib_text: &str,
) -> Result<(), IoError> {
    let t = root.join("training");
    crashd_io::write_velodyne_bin(&t.join("velodyne").join(format!("{id}.bin")), points)?;
    crashd_io::write_label_file(&t.join("label_2").join(format!("{id}.txt")), objects)?;
    crashd_io::write_atomic(&t.join("calib").join(format!("{id}.txt")), calib_text.as_bytes())
}

fn write_list(path: &Path, ids: &[String]) -> Result<(), IoError> {
    let mut s = String::with_capacity(ids.len() * 7);
    for id in ids {
        s.push_str(id);
        s.push('\n');
    }
    crashd_io::write_atomic(path, s.as_bytes())
}

fn csv_rows(id: &str, f: &SimFrame) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    for l in &f.labels {
        let o = &f.scene.objects[l.object];
        let (model, rare, damage) = match &o.car {
            Some(c) => (
                c.shape.model.name(),
                if c.shape.model.is_rare() { "1" } else { "0" },
                c.damage.map_or_else(
                    || "none".to_string(),
                    |d| format!("{:?}-{:?}-{:?}", d.kind, d.side, d.severity).to_lowercase(),
                ),
            ),
            None => ("-", "0", "none".to_string()),
        };
        let _ = writeln!(
            s,
            "{id},{},{},{model},{rare},{damage},{:.2},{},{:.3},{},{:.3}",
            l.object,
            l.class.kitti_name(),
            l.box3.bev_distance(),
            l.points,
            l.visible_share,
            l.occlusion,
            l.truncation
        );
    }
    s
}

const CSV_HEADER: &str = "frame,object,class,model,rare,damage,distance_m,points,visible_share,occlusion,truncation\n";

/// Renders and writes the dataset of `opts`; `progress(done)` is called after each frame (crashd: each scene
/// pair), from worker threads. Frames are rendered in parallel; the bytes do not depend on the thread count.
///
/// # Errors
/// [`SimError::Io`] naming the file that failed, [`SimError::Options`] for zero frames.
pub fn generate(opts: &SimOptions, progress: &(dyn Fn(usize) + Sync)) -> Result<SimSummary, SimError> {
    if opts.frames == 0 {
        return Err(SimError::Options("--frames must be at least 1".to_string()));
    }
    let run = || match opts.kind {
        DatasetKind::Kitti => generate_kitti(opts, progress),
        DatasetKind::Crashd => generate_crashd(opts, progress),
    };
    match opts.threads {
        Some(t) => rayon::ThreadPoolBuilder::new()
            .num_threads(t.max(1))
            .build()
            .map_err(|e| SimError::Options(format!("cannot start {t} worker threads: {e}")))?
            .install(run),
        None => run(),
    }
}

fn generate_kitti(opts: &SimOptions, progress: &(dyn Fn(usize) + Sync)) -> Result<SimSummary, SimError> {
    let rig = rig()?;
    let calib_text = crashd_calib()?.to_kitti_text();
    let root = &opts.out;
    let done = AtomicUsize::new(0);
    let rows: Vec<Result<(usize, usize, usize, String), SimError>> = (0..opts.frames)
        .into_par_iter()
        .map(|i| {
            let id = format!("{i:06}");
            let f = render_kitti_frame(opts.seed, i, &opts.street)?;
            let objects = kitti_objects(&f.labels, &rig, false);
            write_kitti_frame(root, &id, &f.points, &objects, &calib_text)?;
            progress(done.fetch_add(1, Ordering::Relaxed) + 1);
            let dc = objects.iter().filter(|o| o.class_name == "DontCare").count();
            Ok((f.points.len(), objects.len() - dc, dc, csv_rows(&id, &f)))
        })
        .collect();
    let mut summary = SimSummary { frames: opts.frames, ..SimSummary::default() };
    let mut csv = String::from(CSV_HEADER);
    for r in rows {
        let (p, o, dc, rows) = r?;
        summary.points += p;
        summary.objects += o;
        summary.dont_care += dc;
        csv.push_str(&rows);
    }
    let ids: Vec<String> = (0..opts.frames).map(|i| format!("{i:06}")).collect();
    let n_train = opts.frames.div_ceil(2).min(opts.frames);
    write_list(&root.join("ImageSets").join("train.txt"), &ids[..n_train])?;
    write_list(&root.join("ImageSets").join("val.txt"), &ids[n_train..])?;
    write_list(&root.join("ImageSets").join("trainval.txt"), &ids)?;
    crashd_io::write_atomic(&root.join("sim_objects.csv"), csv.as_bytes())?;
    Ok(summary)
}

fn crashd_cars(labels: &[ObjectLabel]) -> Vec<CrashdCar> {
    labels
        .iter()
        .filter(|l| l.class == ObjectClass::Car)
        .map(|l| CrashdCar { box3: l.box3, occluded: i32::from(l.occlusion), truncated: 0.0 })
        .collect()
}

fn generate_crashd(opts: &SimOptions, progress: &(dyn Fn(usize) + Sync)) -> Result<SimSummary, SimError> {
    let rig = rig()?;
    let calib_text = crashd_calib()?.to_kitti_text();
    let kitti_root = opts.out.join("kitti");
    let writer = CrashdWriter::new(&opts.out.join("crashd"))?;
    // One folder writer per class used, damaged and clean, opened up front so frames can be written in parallel.
    let used: Vec<CrashCategory> = {
        let mut v: Vec<CrashCategory> = (0..opts.frames).map(crash_category).collect();
        v.sort();
        v.dedup();
        v
    };
    let mut folders = Vec::with_capacity(2 * used.len());
    for c in &used {
        let cat = crashd_category(c);
        let damaged = writer.folder(&cat)?;
        let clean = writer.folder(&cat.clean_twin())?;
        folders.push((*c, cat, damaged, clean));
    }
    let done = AtomicUsize::new(0);
    let rows: Vec<Result<(usize, usize, String), SimError>> = (0..opts.frames)
        .into_par_iter()
        .map(|s| {
            let (damaged, clean) = render_crash_pair(opts.seed, s)?;
            let cat = crash_category(s);
            let Some((_, _, fw_d, fw_c)) = folders.iter().find(|f| f.0 == cat) else {
                return Err(SimError::Options(format!("no folder for {cat:?}")));
            };
            let native_id = format!("{s:06}");
            fw_d.write_frame(&native_id, &damaged.points, &crashd_cars(&damaged.labels))?;
            fw_c.write_frame(&native_id, &clean.points, &crashd_cars(&clean.labels))?;
            let mut csv = String::new();
            let mut points = 0;
            let mut objects = 0;
            for (k, f) in [(2 * s, &damaged), (2 * s + 1, &clean)] {
                let id = format!("{k:06}");
                let objs = kitti_objects(&f.labels, &rig, true);
                write_kitti_frame(&kitti_root, &id, &f.points, &objs, &calib_text)?;
                csv.push_str(&csv_rows(&id, f));
                points += f.points.len();
                objects += objs.len();
            }
            progress(done.fetch_add(1, Ordering::Relaxed) + 1);
            Ok((points, objects, csv))
        })
        .collect();
    let mut summary = SimSummary { frames: 2 * opts.frames, ..SimSummary::default() };
    let mut csv = String::from(CSV_HEADER);
    for r in rows {
        let (p, o, rows) = r?;
        summary.points += p;
        summary.objects += o;
        csv.push_str(&rows);
    }
    let sets = kitti_root.join("ImageSets");
    let all: Vec<String> = (0..2 * opts.frames).map(|k| format!("{k:06}")).collect();
    let crash: Vec<String> = (0..opts.frames).map(|s| format!("{:06}", 2 * s)).collect();
    let clean: Vec<String> = (0..opts.frames).map(|s| format!("{:06}", 2 * s + 1)).collect();
    write_list(&sets.join("val.txt"), &all)?;
    write_list(&sets.join("crash.txt"), &crash)?;
    write_list(&sets.join("clean.txt"), &clean)?;
    for (c, cat, fw_d, fw_c) in folders {
        let ids_d: Vec<String> =
            (0..opts.frames).filter(|&s| crash_category(s) == c).map(|s| format!("{:06}", 2 * s)).collect();
        let ids_c: Vec<String> =
            (0..opts.frames).filter(|&s| crash_category(s) == c).map(|s| format!("{:06}", 2 * s + 1)).collect();
        write_list(&sets.join(format!("{}.txt", cat.folder)), &ids_d)?;
        write_list(&sets.join(format!("{}.txt", cat.clean_twin().folder)), &ids_c)?;
        fw_d.finish()?;
        fw_c.finish()?;
    }
    crashd_io::write_atomic(&kitti_root.join("sim_objects.csv"), csv.as_bytes())?;
    Ok(summary)
}

/// The generator as a [`FrameSource`]: frame `i` is rendered on demand (kitti: street frame `i`; crashd:
/// frame `2s` is damaged scene `s`, `2s + 1` its clean twin), with labels as the KITTI layout would hold them.
#[derive(Debug, Clone)]
pub struct SimSource {
    /// Dataset kind.
    pub kind: DatasetKind,
    /// Master seed.
    pub seed: u64,
    /// Frames (crashd: scenes; the source then has twice as many frames).
    pub frames: usize,
    /// Street knobs.
    pub street: StreetConfig,
}

impl FrameSource for SimSource {
    fn len(&self) -> usize {
        match self.kind {
            DatasetKind::Kitti => self.frames,
            DatasetKind::Crashd => 2 * self.frames,
        }
    }

    fn id(&self, i: usize) -> Option<String> {
        (i < self.len()).then(|| format!("{i:06}"))
    }

    fn load(&self, i: usize) -> Result<Frame, IoError> {
        let here = Path::new("<vfield-sim>");
        let structure = |msg: String| IoError::Structure { path: here.to_path_buf(), msg };
        if i >= self.len() {
            return Err(structure(format!("frame index {i} out of range (0..{})", self.len())));
        }
        let calib = crashd_calib().map_err(|e| structure(e.to_string()))?;
        let rig = calib.rig();
        let (f, keep) = match self.kind {
            DatasetKind::Kitti => (render_kitti_frame(self.seed, i, &self.street), false),
            DatasetKind::Crashd => {
                (render_crash_pair(self.seed, i / 2).map(|(d, c)| if i.is_multiple_of(2) { d } else { c }), true)
            }
        };
        let f = f.map_err(|e| structure(e.to_string()))?;
        Ok(Frame {
            id: format!("{i:06}"),
            objects: kitti_objects(&f.labels, &rig, keep),
            points: f.points,
            calib: Some(calib),
            meta: FrameMeta { image_size: Some(IMAGE_SIZE), ..FrameMeta::default() },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn categories_map_to_distinct_crashd_folders() {
        let mut names: Vec<String> = CrashCategory::all().iter().map(|c| crashd_category(c).folder).collect();
        assert!(names.contains(&"21_linear_unusual_hard".to_string()));
        names.sort();
        names.dedup();
        assert_eq!(names.len(), 12);
        for n in &names {
            assert!(CrashdCategory::parse(n).is_some(), "{n}");
        }
    }

    #[test]
    fn rounding_never_writes_negative_zero() {
        assert_eq!(r2(-0.001).to_string(), "0");
        assert_eq!(r2(1.234), 1.23);
        assert_eq!(Profile::parse("smoke"), Some(Profile::Smoke));
        assert_eq!(Profile::parse("big"), None);
    }
}
