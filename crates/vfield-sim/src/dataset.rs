//! Whole datasets: frames rendered in parallel (rayon) and written through crashd-io in the KITTI layout (and, for
//! `crashd`, the native CrashD layout too; for `waymo`, the Waymo-in-KITTI-format layout); named size profiles;
//! the generator as a `crashd_io::FrameSource`.
//! A run writes `vfield-manifest.json` first (unfinished) and last (finished), refuses a non-empty `--out` of
//! another run, and resumes into one of its own. Details: docs/SIM.md, "Complete datasets" and "Module notes".

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use crashd_io::crashd::{CarKind, CrashdCar, CrashdCategory, CrashdWriter, Intensity};
use crashd_io::manifest::{MANIFEST_FILE, Manifest, SIM_OBJECT_TABLE};
use crashd_io::{Calib, CameraRig, ExtraChannels, IoError, Object};
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

use crate::calib::{IMAGE_SIZE, KittiCalib, WAYMO_IMAGE_SIZE, WaymoCalib};
use crate::damage::{DamageKind, Severity};
use crate::label::{self, ObjectLabel};
use crate::noise;
use crate::render::{self, Scan};
use crate::scene::{self, CrashCategory, ObjectClass, Scene, StreetConfig, StreetDomain};
use crate::sensor::{Sensor, WAYMO_VEHICLE_FROM_SENSOR_M};
use crate::waymo;

mod source;
pub use source::SimSource;

/// Errors of the dataset writers.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A file could not be written (the error names it).
    #[error(transparent)]
    Io(#[from] IoError),
    /// The calibration constants did not give a camera rig.
    #[error("a built-in calibration (KITTI's or the Waymo front camera's) is singular")]
    Calibration,
    /// An option is out of range.
    #[error("invalid option: {0}")]
    Options(String),
    /// The output folder holds files, and no manifest of this simulator says they are this run's.
    #[error(
        "{}: not empty ({found}) and not written by vfield sim (no {MANIFEST_FILE}): refusing to write a dataset \
         into it; give a fresh --out (a folder that does not exist yet or is empty)",
        dir.display()
    )]
    OutNotEmpty {
        /// The output folder.
        dir: PathBuf,
        /// What is in it (an entry's name).
        found: String,
    },
    /// The output folder holds the dataset of another run (other options or another version).
    #[error(
        "{}: holds the dataset of another run (`{theirs}`, {}), not of this one (`{ours}`): {}; give a fresh \
         --out, or delete {} first",
        dir.display(),
        if *finished { "finished" } else { "unfinished" },
        differences.join(", "),
        dir.display()
    )]
    OtherRun {
        /// The output folder.
        dir: PathBuf,
        /// The command of the run that wrote it.
        theirs: String,
        /// This run's.
        ours: String,
        /// The options that differ (`key: ours vs theirs`).
        differences: Vec<String>,
        /// Whether that run finished.
        finished: bool,
    },
}

/// The most frames (kitti) or scenes (crashd) one run renders: about 1.8 TB of KITTI-like frames, far more than
/// any use; a larger `--frames` is a typo, refused before anything is allocated.
pub const MAX_FRAMES: usize = 1_000_000;
/// The most worker threads a run starts.
pub const MAX_THREADS: usize = 1024;
/// The name the manifest gives the writer.
pub const TOOL: &str = "vfield-sim";

/// Which dataset to render.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DatasetKind {
    /// KITTI-like street scenes.
    Kitti,
    /// CrashD-like lots: damaged scenes with their clean twins.
    Crashd,
    /// Waymo-like US streets seen by Waymo's top LiDAR, in the Waymo-in-KITTI-format layout (docs/SIM.md,
    /// "Waymo-like").
    Waymo,
}

impl DatasetKind {
    /// The name the command line and the manifest use: `kitti`, `crashd`, `waymo`.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Kitti => "kitti",
            Self::Crashd => "crashd",
            Self::Waymo => "waymo",
        }
    }

    /// The kind of a name.
    #[must_use]
    pub fn from_name(name: &str) -> Option<Self> {
        [Self::Kitti, Self::Crashd, Self::Waymo].into_iter().find(|k| k.name() == name)
    }

    /// The version of what the simulator renders for this kind. It changes whenever the same options give other
    /// files (the test `tests/datasets.rs`, `each_render_version_names_what_is_rendered`, holds a summary of each
    /// kind's smoke files beside its version and fails until both are updated), so that a benchmark's dataset job,
    /// whose fingerprint includes it, renders again after such a change. CrashD-like 2: the damage calibrated to
    /// the paper's (docs/SIM.md, "Damage"); 3: rare lots draw their styles by `CarModel::CRASHD_RARE_MIX`.
    #[must_use]
    pub fn render_version(self) -> u32 {
        match self {
            Self::Kitti | Self::Waymo => 1,
            Self::Crashd => 3,
        }
    }
}

/// Named sizes.
///
/// | profile | kitti | crashd (both layouts) | waymo |
/// |---|---|---|---|
/// | `smoke` (CI tests) | 4 frames (2 train, 2 val), 7 MB | 12 scenes (one per class) = 24 frames, 60 MB | 4 frames (2 / 2) |
/// | `quick` (the benchmark's default run) | 400 frames (200 / 200), 740 MB | 120 scenes (10 per class) = 240 frames, 700 MB | 200 frames (100 / 100) |
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Profile {
    /// Tiny, seconds: for tests.
    Smoke,
    /// A few hundred frames: the embedded default of the benchmark.
    Quick,
}

impl Profile {
    /// Frames (kitti, waymo) or scenes (crashd) of this profile.
    #[must_use]
    pub fn frames(self, kind: DatasetKind) -> usize {
        match (self, kind) {
            (Self::Smoke, DatasetKind::Kitti | DatasetKind::Waymo) => 4,
            (Self::Smoke, DatasetKind::Crashd) => 12,
            (Self::Quick, DatasetKind::Kitti) => 400,
            (Self::Quick, DatasetKind::Crashd) => 120,
            (Self::Quick, DatasetKind::Waymo) => 200,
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
    /// Frames (kitti, waymo) or damaged scenes, each with a clean twin (crashd).
    pub frames: usize,
    /// Master seed: the same seed gives the same bytes.
    pub seed: u64,
    /// Output folder.
    pub out: PathBuf,
    /// Street-scene knobs (kitti, waymo).
    pub street: StreetConfig,
    /// Worker threads; `None`: rayon's global pool (all cores, or `RAYON_NUM_THREADS`).
    pub threads: Option<usize>,
}

impl SimOptions {
    /// The options that determine the bytes written (not `out`, not `threads`), as the manifest records them.
    #[must_use]
    pub fn manifest_options(&self) -> BTreeMap<String, String> {
        let kind = self.kind.name();
        let st = &self.street;
        [
            ("kind", kind.to_string()),
            ("frames", self.frames.to_string()),
            ("seed", self.seed.to_string()),
            ("street.max_cars", st.max_cars.to_string()),
            ("street.rare_share", st.rare_share.to_string()),
            ("street.max_pedestrians", st.max_pedestrians.to_string()),
            ("street.max_cyclists", st.max_cyclists.to_string()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect()
    }

    /// The command that renders this set, without `--out` (a street configuration other than the default, which
    /// only the library sets, is named as such).
    #[must_use]
    pub fn command(&self) -> String {
        let kind = self.kind.name();
        let street = if self.street == StreetConfig::default() { "" } else { " (library street configuration)" };
        format!("vfield sim {kind} --frames {} --seed {}{street}", self.frames, self.seed)
    }

    /// Frames the set holds in its KITTI layout (crashd: damaged + clean; waymo: its Waymo-in-KITTI-format
    /// layout).
    #[must_use]
    pub fn kitti_frames(&self) -> usize {
        match self.kind {
            DatasetKind::Kitti | DatasetKind::Waymo => self.frames,
            DatasetKind::Crashd => 2 * self.frames,
        }
    }

    /// This run's manifest.
    #[must_use]
    pub fn manifest(&self, finished: bool, folders: BTreeMap<String, u64>) -> Manifest {
        Manifest {
            tool: TOOL.to_string(),
            version: env!("CARGO_PKG_VERSION").to_string(),
            command: self.command(),
            options: self.manifest_options(),
            frames: self.kitti_frames() as u64,
            folders,
            finished,
        }
    }

    /// Checks the sizes: `1..=MAX_FRAMES` frames, at most [`MAX_THREADS`] threads.
    ///
    /// # Errors
    /// [`SimError::Options`] naming the option and its bound.
    pub fn validate(&self) -> Result<(), SimError> {
        if self.frames == 0 {
            return Err(SimError::Options("--frames must be at least 1".to_string()));
        }
        if self.frames > MAX_FRAMES {
            return Err(SimError::Options(format!(
                "--frames {} is more than the {MAX_FRAMES} frames (kitti, waymo) or scenes (crashd) one run renders",
                self.frames
            )));
        }
        if let Some(t) = self.threads
            && t > MAX_THREADS
        {
            return Err(SimError::Options(format!("--threads {t} is more than {MAX_THREADS}")));
        }
        Ok(())
    }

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
    /// The output folder held an earlier try of this same run (its manifest), which this run finished.
    pub resumed: bool,
    /// Temporary files of interrupted writes removed before rendering.
    pub removed_temp_files: usize,
}

/// How [`prepare_out`] found the output folder.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutState {
    /// Absent or empty: a fresh set.
    Fresh,
    /// It holds this same run (same options, same version), unfinished or finished: written again, the same
    /// bytes; `removed_temp_files` temporary files of a killed writer were removed.
    Resumed {
        /// Whether that run had finished.
        finished: bool,
        /// Temporary files removed.
        removed_temp_files: usize,
    },
}

/// Decides whether `opts.out` may be written and prepares it: a missing or empty folder is fresh; a folder whose
/// `vfield-manifest.json` is this run's (same tool, version and options) is resumed, its temporary files of
/// interrupted writes removed; anything else is refused. Then writes the manifest with `finished: false`, so a
/// set is marked as unfinished before its first frame.
///
/// # Errors
/// [`SimError::OutNotEmpty`] for a folder of files without a manifest (or with an unreadable one),
/// [`SimError::Options`] for a path that is a file, [`SimError::OtherRun`] for another run's set; [`SimError::Io`] for a listing or write failure.
pub fn prepare_out(opts: &SimOptions) -> Result<OutState, SimError> {
    let dir = &opts.out;
    let ours = opts.manifest(false, BTreeMap::new());
    if dir.exists() && !dir.is_dir() {
        return Err(SimError::Options(format!("--out {}: is a file, not a folder", dir.display())));
    }
    let state = match std::fs::read_dir(dir) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => OutState::Fresh,
        Err(e) => return Err(SimError::Io(IoError::Os { path: dir.clone(), source: e })),
        Ok(rd) => {
            let mut entries: Vec<String> = Vec::new();
            for e in rd {
                let e = e.map_err(|source| IoError::Os { path: dir.clone(), source })?;
                let name = e.file_name().to_string_lossy().into_owned();
                if !crashd_io::atomic::is_temp_name(&name) {
                    entries.push(name);
                }
            }
            entries.sort();
            let manifest_path = dir.join(MANIFEST_FILE);
            if entries.is_empty() {
                OutState::Fresh
            } else if !manifest_path.is_file() {
                let shown = entries.iter().take(3).cloned().collect::<Vec<_>>().join(", ");
                let more = if entries.len() > 3 { format!(" and {} more", entries.len() - 3) } else { String::new() };
                return Err(SimError::OutNotEmpty { dir: dir.clone(), found: format!("{shown}{more}") });
            } else {
                let theirs = Manifest::read(&manifest_path).map_err(|e| SimError::OutNotEmpty {
                    dir: dir.clone(),
                    found: format!("its {MANIFEST_FILE} is unreadable: {e}"),
                })?;
                if theirs.tool != TOOL || !theirs.same_run(&ours) {
                    return Err(SimError::OtherRun {
                        dir: dir.clone(),
                        theirs: theirs.command.clone(),
                        ours: ours.command.clone(),
                        differences: ours.differences(&theirs),
                        finished: theirs.finished,
                    });
                }
                OutState::Resumed { finished: theirs.finished, removed_temp_files: 0 }
            }
        }
    };
    // Temporary files of a killed writer (also next to a manifest that was being written) go first.
    let removed =
        if dir.is_dir() { crashd_io::atomic::remove_temp_files(dir, crashd_io::manifest::SURVEY_DEPTH)? } else { 0 };
    ours.write(dir)?;
    Ok(match state {
        OutState::Fresh => OutState::Fresh,
        OutState::Resumed { finished, .. } => OutState::Resumed { finished, removed_temp_files: removed },
    })
}

/// One rendered frame.
#[derive(Debug, Clone)]
pub struct SimFrame {
    /// `[x, y, z, intensity]`, in the frame the dataset is written in (KITTI: the LiDAR frame; Waymo: the
    /// vehicle frame, in range-image order).
    pub points: Vec<[f32; 4]>,
    /// Channels past the fourth, as the files hold them (Waymo: elongation and range-image index); `None` for
    /// the 4-float layouts.
    pub extra: Option<ExtraChannels>,
    /// Ground truth of every scene object, boxes in the frame of `points`.
    pub labels: Vec<ObjectLabel>,
    /// The scene (meshes, objects with car model and damage), in the sensor's LiDAR frame.
    pub scene: Scene,
    /// The raw render (ring, column, instance per point), in the sensor's LiDAR frame and sweep order.
    pub scan: Scan,
}

/// The sensor of a dataset (its per-beam dropout is drawn from the master seed: one physical sensor).
#[must_use]
pub fn dataset_sensor(seed: u64) -> Sensor {
    Sensor::kitti_hdl64(noise::mix(seed, noise::salt("sensor")))
}

/// The top LiDAR of a Waymo-like dataset (per-beam dropout and gain drawn from the master seed).
#[must_use]
pub fn waymo_dataset_sensor(seed: u64) -> Sensor {
    Sensor::waymo_top(noise::mix(seed, noise::salt("waymo-sensor")))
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

/// The calibration every Waymo-like frame is written with ([`WaymoCalib::front`]: `P0`-`P3` the front camera,
/// `R0_rect = I`, `Tr_velo_to_cam` from the vehicle frame).
///
/// # Errors
/// [`SimError::Calibration`] if the constants were singular (they are not).
pub fn waymo_calib() -> Result<Calib, SimError> {
    let w = WaymoCalib::front();
    Calib::new([w.p; 4], Matrix3::identity(), w.cam_from_vehicle, None).map_err(|_| SimError::Calibration)
}

fn render_scene(scene: Scene, sensor: &Sensor, scan_seed: u64, rig: &CameraRig) -> SimFrame {
    let scan = render::scan(&scene.world, sensor, scan_seed);
    let labels = label::label_objects(&scene, &scan, sensor, rig, IMAGE_SIZE);
    SimFrame { points: scan.points.clone(), extra: None, labels, scene, scan }
}

/// The id of Waymo-like frame `index` of a set of `frames`: mmdetection3d's 7 digits, prefix `0` for the
/// training half and `1` for the validation half (`0000000`, `0000001`, ..., `1000000`, ...), as the converted
/// sample's `0000000.bin` and `1000000.bin`.
#[must_use]
pub fn waymo_frame_id(index: usize, frames: usize) -> String {
    let n_train = frames.div_ceil(2);
    if index < n_train { format!("0{index:06}") } else { format!("1{:06}", index - n_train) }
}

/// Renders Waymo-like frame `index` of the dataset with master `seed`: a US street ([`StreetDomain::waymo`]) seen
/// by [`waymo_dataset_sensor`], points and label boxes moved into the Waymo vehicle frame (ground at z = 0 under
/// the car) and put in range-image order, with the elongation and range-image index channels. Its streets are
/// drawn from other streams than the KITTI-like frames of the same seed.
///
/// # Errors
/// [`SimError::Calibration`] only.
pub fn render_waymo_frame(seed: u64, index: usize, street: &StreetConfig) -> Result<SimFrame, SimError> {
    let frame_seed = noise::mix(noise::mix(seed, noise::salt("waymo")), index as u64);
    let sensor = waymo_dataset_sensor(seed);
    let scene = scene::street_scene_in(frame_seed, street, &StreetDomain::waymo());
    let t = WAYMO_VEHICLE_FROM_SENSOR_M;
    let rig = WaymoCalib::front().rig(t).ok_or(SimError::Calibration)?;
    let scan = render::scan(&scene.world, &sensor, noise::mix(frame_seed, noise::salt("scan")));
    let mut labels = label::label_objects(&scene, &scan, &sensor, &rig, WAYMO_IMAGE_SIZE);
    // Camera boxes, 2D boxes and alpha describe the camera: the same in both frames; only the LiDAR box moves.
    for l in &mut labels {
        l.box3.center += Vector3::from(t);
    }
    let sweep = waymo::vehicle_sweep(&sensor, &scan);
    Ok(SimFrame {
        points: sweep.points,
        extra: Some(ExtraChannels { width: waymo::EXTRA_WIDTH, data: sweep.extra }),
        labels,
        scene,
        scan,
    })
}

/// The label objects of a Waymo-like frame as `label_0` holds them: every object with at least one LiDAR point,
/// all around the car (Waymo labels 360 degrees; objects outside the front camera get an empty 2D box and
/// truncation 1), none without points (as the conversion drops empty boxes), no DontCare; KITTI's two decimals,
/// the LiDAR box recomputed from the rounded camera box with `rig` (vehicle frame).
#[must_use]
pub fn waymo_objects(labels: &[ObjectLabel], rig: &CameraRig) -> Vec<Object> {
    let seen: Vec<ObjectLabel> = labels.iter().filter(|l| l.points > 0).cloned().collect();
    kitti_objects(&seen, rig, true)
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

/// The seed of CrashD scene `index` of a set rendered with `seed`.
fn crash_scene_seed(seed: u64, index: usize) -> u64 {
    noise::mix(seed, index as u64)
}

/// The lot of CrashD scene `index` (its cars, their places and damage; no sweep): what
/// [`render_crash_pair`] renders.
#[must_use]
pub fn crash_lot(seed: u64, index: usize) -> scene::CrashPair {
    scene::crash_pair(crash_scene_seed(seed, index), crash_category(index))
}

/// Renders CrashD scene `index`: `(damaged, clean twin)`, same cars, places and sensor randomness.
///
/// # Errors
/// [`SimError::Calibration`] only.
pub fn render_crash_pair(seed: u64, index: usize) -> Result<(SimFrame, SimFrame), SimError> {
    let frame_seed = crash_scene_seed(seed, index);
    let sensor = dataset_sensor(seed);
    let pair = crash_lot(seed, index);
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
/// The output folder is checked and marked first ([`prepare_out`]: fresh, or an earlier try of this same run,
/// which is written again and so finished); the manifest is rewritten with `finished: true` and the file count
/// of every folder ([`crashd_io::manifest::survey`]) after the last file.
///
/// # Errors
/// [`SimError::Options`] for sizes out of range ([`SimOptions::validate`]), before anything is allocated or
/// written; [`SimError::OutNotEmpty`] / [`SimError::OtherRun`] for an output folder that is not this run's;
/// [`SimError::Io`] naming the file that failed.
pub fn generate(opts: &SimOptions, progress: &(dyn Fn(usize) + Sync)) -> Result<SimSummary, SimError> {
    opts.validate()?;
    let state = prepare_out(opts)?;
    let run = || match opts.kind {
        DatasetKind::Kitti => generate_kitti(opts, progress),
        DatasetKind::Crashd => generate_crashd(opts, progress),
        DatasetKind::Waymo => generate_waymo(opts, progress),
    };
    let mut summary = match opts.threads {
        Some(t) => rayon::ThreadPoolBuilder::new()
            .num_threads(t.max(1))
            .build()
            .map_err(|e| SimError::Options(format!("cannot start {t} worker threads: {e}")))?
            .install(run),
        None => run(),
    }?;
    let folders = crashd_io::manifest::survey(&opts.out)?;
    opts.manifest(true, folders).write(&opts.out)?;
    if let OutState::Resumed { removed_temp_files, .. } = state {
        summary.resumed = true;
        summary.removed_temp_files = removed_temp_files;
    }
    Ok(summary)
}

/// What one frame (or scene pair) wrote: points, objects, DontCare regions, its rows of the object table.
type Written = (usize, usize, usize, String);

/// The summary of `frames` written frames and the object table (header first), in frame order; the first
/// frame's error if one failed.
fn fold_rows(frames: usize, rows: Vec<Result<Written, SimError>>) -> Result<(SimSummary, String), SimError> {
    let mut summary = SimSummary { frames, ..SimSummary::default() };
    let mut csv = String::from(CSV_HEADER);
    for r in rows {
        let (points, objects, dont_care, rows) = r?;
        summary.points += points;
        summary.objects += objects;
        summary.dont_care += dont_care;
        csv.push_str(&rows);
    }
    Ok((summary, csv))
}

fn generate_kitti(opts: &SimOptions, progress: &(dyn Fn(usize) + Sync)) -> Result<SimSummary, SimError> {
    let rig = rig()?;
    let calib_text = crashd_calib()?.to_kitti_text();
    let root = &opts.out;
    let done = AtomicUsize::new(0);
    let rows: Vec<Result<Written, SimError>> = (0..opts.frames)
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
    let (summary, csv) = fold_rows(opts.frames, rows)?;
    let ids: Vec<String> = (0..opts.frames).map(|i| format!("{i:06}")).collect();
    let n_train = opts.frames.div_ceil(2).min(opts.frames);
    write_list(&root.join("ImageSets").join("train.txt"), &ids[..n_train])?;
    write_list(&root.join("ImageSets").join("val.txt"), &ids[n_train..])?;
    write_list(&root.join("ImageSets").join("trainval.txt"), &ids)?;
    crashd_io::write_atomic(&root.join(SIM_OBJECT_TABLE), csv.as_bytes())?;
    Ok(summary)
}

/// `waymo`: `training/{velodyne,label_0,calib}/<id>.*` with 6 floats per point, `ImageSets/{train,val,trainval}`
/// (ids of [`waymo_frame_id`]), `sim_objects.csv`.
fn generate_waymo(opts: &SimOptions, progress: &(dyn Fn(usize) + Sync)) -> Result<SimSummary, SimError> {
    let calib = waymo_calib()?;
    let calib_text = calib.to_kitti_text();
    let rig = calib.rig();
    let t = opts.out.join("training");
    let done = AtomicUsize::new(0);
    let rows: Vec<Result<Written, SimError>> = (0..opts.frames)
        .into_par_iter()
        .map(|i| {
            let id = waymo_frame_id(i, opts.frames);
            let f = render_waymo_frame(opts.seed, i, &opts.street)?;
            let objects = waymo_objects(&f.labels, &rig);
            let csv = csv_rows(&id, &f);
            let points = crashd_io::Points {
                extra: f.extra.map_or_else(Vec::new, |e| e.data),
                xyzi: f.points,
                extra_width: waymo::EXTRA_WIDTH,
                dropped_non_finite: 0,
            };
            crashd_io::points::write_points(&t.join("velodyne").join(format!("{id}.bin")), &points)?;
            crashd_io::write_label_file(&t.join("label_0").join(format!("{id}.txt")), &objects)?;
            crashd_io::write_atomic(&t.join("calib").join(format!("{id}.txt")), calib_text.as_bytes())?;
            progress(done.fetch_add(1, Ordering::Relaxed) + 1);
            Ok((points.xyzi.len(), objects.len(), 0, csv))
        })
        .collect();
    let (summary, csv) = fold_rows(opts.frames, rows)?;
    let ids: Vec<String> = (0..opts.frames).map(|i| waymo_frame_id(i, opts.frames)).collect();
    let n_train = opts.frames.div_ceil(2);
    let sets = opts.out.join("ImageSets");
    write_list(&sets.join("train.txt"), &ids[..n_train])?;
    write_list(&sets.join("val.txt"), &ids[n_train..])?;
    write_list(&sets.join("trainval.txt"), &ids)?;
    crashd_io::write_atomic(&opts.out.join(SIM_OBJECT_TABLE), csv.as_bytes())?;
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
    let rows: Vec<Result<Written, SimError>> = (0..opts.frames)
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
            Ok((points, objects, 0, csv))
        })
        .collect();
    let (summary, csv) = fold_rows(2 * opts.frames, rows)?;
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
    crashd_io::write_atomic(&kitti_root.join(SIM_OBJECT_TABLE), csv.as_bytes())?;
    Ok(summary)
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
