//! [`CrashdDir`]: a CrashD root or class folder as a [`FrameSource`]; links damaged / clean twins and checks the
//! corner arrays against the pickled boxes, recording every disagreement as a warning naming the file.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use vfield_geom::{Box3, wrap_angle};

use super::INFOS_FILE;
use super::record::{CrashdRecord, LocationConvention, RotationConvention, box_from_corners, records_from_value};
use crate::inspect::Warning;
use crate::pickle::read_pickle;
use crate::twin::{CarKind, CrashdCategory, CrashdFrameInfo, Damage, Intensity};
use crate::{BinOptions, Calib, Frame, FrameMeta, FrameSource, IoError, Object};

/// How to read a CrashD directory.
#[derive(Debug, Clone, PartialEq)]
pub struct CrashdOptions {
    /// Point layout of `lidar/*.bin` (assumed 4 floats like KITTI; not stated by the format description).
    pub bin: BinOptions,
    /// With 4 floats per point: check a `.bin` whose size also fits 3 floats per point (a multiple of 48 bytes)
    /// for plausibility before reading it as 4 ([`crate::points::implausible_points`]: intensity in [0, 255],
    /// |z| <= 20 m); one that fails as 4 and passes as 3 is read as 3, with a frame warning either way.
    pub check_point_width: bool,
    /// Calibration attached to every frame (CrashD has none): camera boxes and 2D boxes are derived with it.
    pub calib: Option<Calib>,
    /// Image size used for 2D boxes.
    pub image_size: (u32, u32),
    /// Reading of `rotation_y`.
    pub rotation: RotationConvention,
    /// Reading of `location`.
    pub location: LocationConvention,
    /// Corner / pickle disagreement above which a warning is recorded, metres (centre and size).
    pub tolerance_m: f64,
    /// Same, radians (yaw).
    pub tolerance_rad: f64,
}

impl Default for CrashdOptions {
    fn default() -> Self {
        Self {
            bin: BinOptions::kitti(),
            check_point_width: true,
            calib: Some(Calib::nominal_kitti()),
            image_size: crate::kitti::DEFAULT_IMAGE_SIZE,
            rotation: RotationConvention::Auto,
            location: LocationConvention::Auto,
            tolerance_m: 0.01,
            tolerance_rad: 0.01,
        }
    }
}

/// One class folder.
#[derive(Debug, Clone)]
pub struct ClassFolder {
    /// The folder.
    pub dir: PathBuf,
    /// Its category.
    pub category: CrashdCategory,
    /// Records of its info pickle, by frame id (canonical: leading zeros stripped); the error when it failed
    /// (the folder's frames return it).
    records: Result<HashMap<String, Vec<CrashdRecord>>, Arc<IoError>>,
}

fn canon(id: &str) -> String {
    id.parse::<u64>().map(|n| n.to_string()).unwrap_or_else(|_| id.to_string())
}

/// A CrashD directory: class folders (or a single class folder) with `lidar/`, `anno/` and the info pickle, under
/// one root or several (the two published downloads).
#[derive(Debug)]
pub struct CrashdDir {
    roots: Vec<PathBuf>,
    folders: Vec<ClassFolder>,
    frames: Vec<(usize, String)>,
    twins: Vec<Option<usize>>,
    opts: CrashdOptions,
    problems: Vec<IoError>,
    warnings: Vec<Warning>,
}

/// Whether `dir` looks like a CrashD class folder (`lidar/` plus `anno/` or the info pickle).
#[must_use]
pub fn is_class_folder(dir: &Path) -> bool {
    dir.join("lidar").is_dir() && (dir.join("anno").is_dir() || dir.join(INFOS_FILE).is_file())
}

fn sub_dirs(dir: &Path) -> Result<Vec<PathBuf>, IoError> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).map_err(|e| IoError::os(dir, e))? {
        let p = e.map_err(|e| IoError::os(dir, e))?.path();
        if p.is_dir() {
            out.push(p);
        }
    }
    out.sort();
    Ok(out)
}

/// The class folders of a CrashD root, sorted: the root itself when it is one ([`is_class_folder`]); else its
/// sub-folders that are class folders and, one level deeper, the class folders inside its other sub-folders (a
/// download unpacked with an extra top folder, e.g. `crashd/CrashD_damaged/21_linear_unusual_hard`). Empty when
/// there is none.
///
/// # Errors
/// [`IoError::Missing`] / [`IoError::Os`] when `root` or one of its sub-folders cannot be listed.
pub fn class_folders(root: &Path) -> Result<Vec<PathBuf>, IoError> {
    if is_class_folder(root) {
        return Ok(vec![root.to_path_buf()]);
    }
    let mut dirs = Vec::new();
    for child in sub_dirs(root)? {
        if is_class_folder(&child) {
            dirs.push(child);
        } else {
            dirs.extend(sub_dirs(&child)?.into_iter().filter(|g| is_class_folder(g)));
        }
    }
    dirs.sort();
    Ok(dirs)
}

fn folder_name(dir: &Path) -> String {
    dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
}

fn folder_warning(dir: &Path, warning: String) -> Warning {
    Warning { frame: folder_name(dir), warning: format!("{}: {warning}", dir.display()) }
}

/// The class name of every CrashD object: the format's lower-case `car` (a pickled `type` is lower-cased, and
/// boxes without a pickled record get this name), so that one dataset never mixes `Car` and `car`.
pub const CAR: &str = "car";

impl CrashdDir {
    /// Opens a CrashD root (a class folder, a folder of class folders, or one folder further up: see
    /// [`class_folders`]). A broken info pickle does not fail the open: it is reported by [`Self::problems`] and by
    /// every `load` of that folder; a folder name that is not a class and a folder without an info pickle are
    /// reported by [`Self::warnings`].
    ///
    /// # Errors
    /// [`IoError::Missing`] when there is no class folder; [`IoError::Os`] when a folder cannot be listed.
    pub fn open(root: &Path, opts: CrashdOptions) -> Result<Self, IoError> {
        Self::open_roots(&[root.to_path_buf()], opts)
    }

    /// Opens several CrashD roots as one dataset. CrashD is published as two downloads (scenes with undamaged cars,
    /// scenes with damaged cars), which may unpack under separate roots: the twins of one are in the other. Each
    /// root is read as by [`Self::open`]; class folders are sorted by name across roots, so the order of `roots`
    /// does not matter. A folder reached twice (the same root given twice) is read once; a second folder with the
    /// name of one already found is skipped and reported by [`Self::problems`].
    ///
    /// # Errors
    /// [`IoError::Missing`] when `roots` is empty or one of them holds no class folder; [`IoError::Os`] when a
    /// folder cannot be listed.
    pub fn open_roots(roots: &[PathBuf], opts: CrashdOptions) -> Result<Self, IoError> {
        if roots.is_empty() {
            return Err(IoError::Missing { path: PathBuf::new(), what: "a CrashD root (none given)".to_string() });
        }
        let mut problems = Vec::new();
        let mut warnings = Vec::new();
        let mut by_name: HashMap<String, PathBuf> = HashMap::new();
        let mut seen = HashSet::new();
        let mut dirs: Vec<(String, PathBuf)> = Vec::new();
        for root in roots {
            let found = class_folders(root)?;
            if found.is_empty() {
                return Err(IoError::Missing {
                    path: root.clone(),
                    what: "CrashD class folders (with lidar/ and anno/), directly or one folder down".to_string(),
                });
            }
            for dir in found {
                if !seen.insert(std::fs::canonicalize(&dir).unwrap_or_else(|_| dir.clone())) {
                    continue;
                }
                let name = folder_name(&dir);
                if let Some(first) = by_name.get(&name) {
                    let msg = format!("a class folder {name} was already found at {}: skipped", first.display());
                    problems.push(IoError::structure(&dir, msg));
                    continue;
                }
                by_name.insert(name.clone(), dir.clone());
                dirs.push((name, dir));
            }
        }
        dirs.sort();
        let mut folders = Vec::new();
        for (name, dir) in dirs {
            let category = CrashdCategory::parse(&name).unwrap_or_else(|| {
                warnings.push(folder_warning(
                    &dir,
                    "folder name is not a CrashD class (e.g. 21_linear_unusual_hard, clean_ex21): its frames get \
                     category `unknown` and no twin"
                        .to_string(),
                ));
                CrashdCategory::unknown(&name)
            });
            let pkl = dir.join(INFOS_FILE);
            let records = if pkl.is_file() {
                match read_pickle(&pkl).and_then(|v| records_from_value(&v, &pkl)) {
                    Ok(recs) => {
                        let mut m: HashMap<String, Vec<CrashdRecord>> = HashMap::new();
                        for r in recs {
                            m.entry(canon(&r.frame)).or_default().push(r);
                        }
                        Ok(m)
                    }
                    Err(e) => {
                        let e = Arc::new(e);
                        problems.push(IoError::Earlier { what: "info pickle", source: e.clone() });
                        Err(e)
                    }
                }
            } else {
                warnings.push(folder_warning(
                    &dir,
                    format!(
                        "no {INFOS_FILE}: boxes come from the anno/*.npy corners alone (class `{CAR}`, occlusion \
                         and truncation 0)"
                    ),
                ));
                Ok(HashMap::new())
            };
            folders.push(ClassFolder { dir, category, records });
        }
        // Clean folders inherit car kind and intensity from the damaged folder with the same number.
        let facets: HashMap<u32, (Option<CarKind>, Option<Intensity>)> = folders
            .iter()
            .filter(|f| is_damaged(&f.category))
            .filter_map(|f| Some((f.category.number?, (f.category.car, f.category.intensity))))
            .collect();
        for f in &mut folders {
            if f.category.damage == Damage::Clean
                && let Some(n) = f.category.number
                && let Some((car, int)) = facets.get(&n)
            {
                f.category.car = f.category.car.or(*car);
                f.category.intensity = f.category.intensity.or(*int);
            }
        }
        let mut frames = Vec::new();
        for (fi, f) in folders.iter().enumerate() {
            for stem in crate::kitti::list_stems(&f.dir.join("lidar"), "bin")? {
                frames.push((fi, stem));
            }
        }
        let twins = link_twins(&folders, &frames);
        Ok(Self { roots: roots.to_vec(), folders, frames, twins, opts, problems, warnings })
    }

    /// The roots given to [`Self::open`] / [`Self::open_roots`].
    #[must_use]
    pub fn roots(&self) -> &[PathBuf] {
        &self.roots
    }

    /// Class folders, sorted by name.
    #[must_use]
    pub fn folders(&self) -> &[ClassFolder] {
        &self.folders
    }

    /// Problems found while opening (unreadable info pickle, a class folder name found under two roots).
    #[must_use]
    pub fn problems(&self) -> &[IoError] {
        &self.problems
    }

    /// Moves the open-time problems out (for reports that own them).
    pub fn take_problems(&mut self) -> Vec<IoError> {
        std::mem::take(&mut self.problems)
    }

    /// Non-fatal findings of the open, one per class folder: a folder name that is not a CrashD class (category
    /// `unknown`), a folder without an info pickle (boxes from the corners alone). `frame` names the folder.
    #[must_use]
    pub fn warnings(&self) -> &[Warning] {
        &self.warnings
    }

    /// Moves the open-time warnings out (for reports that own them).
    pub fn take_warnings(&mut self) -> Vec<Warning> {
        std::mem::take(&mut self.warnings)
    }

    /// The class folder of frame `i` and the frame's file stem.
    #[must_use]
    pub fn frame_key(&self, i: usize) -> Option<(&ClassFolder, &str)> {
        let (fi, stem) = self.frames.get(i)?;
        Some((&self.folders[*fi], stem.as_str()))
    }

    /// Index of the twin of frame `i` (same frame id in the clean / damaged folder of the same class number).
    #[must_use]
    pub fn twin(&self, i: usize) -> Option<usize> {
        self.twins.get(i).copied().flatten()
    }

    fn load_frame(&self, i: usize) -> Result<Frame, IoError> {
        let Some((fi, stem)) = self.frames.get(i) else {
            return Err(crate::frame::out_of_range(&self.roots[0], i, self.frames.len()));
        };
        let folder = &self.folders[*fi];
        let lidar = folder.dir.join("lidar").join(format!("{stem}.bin"));
        let (pts, width_warning) = self.read_lidar(&lidar)?;
        let mut meta = FrameMeta {
            lidar_path: Some(lidar),
            dropped_non_finite: pts.dropped_non_finite,
            image_size: Some(self.opts.image_size),
            warnings: width_warning.into_iter().collect(),
            ..FrameMeta::default()
        };
        meta.extra = (pts.extra_width > 0).then_some(crate::ExtraChannels { width: pts.extra_width, data: pts.extra });
        let npy = folder.dir.join("anno").join(format!("{stem}.npy"));
        let corners = if npy.is_file() { Some(crate::npy::read_corners_npy(&npy)?) } else { None };
        let records: Vec<CrashdRecord> = match &folder.records {
            Ok(m) => m.get(&canon(stem)).cloned().unwrap_or_default(),
            Err(e) => return Err(IoError::Earlier { what: "info pickle", source: e.clone() }),
        };
        let pkl_path = folder.dir.join(INFOS_FILE);
        let has_pkl = pkl_path.is_file();
        if corners.is_none() && !has_pkl {
            meta.warnings.push(format!("{}: no anno/{stem}.npy and no {INFOS_FILE}: no boxes", folder.dir.display()));
        }
        let mut boxes: Vec<(Box3, Option<&CrashdRecord>)> = Vec::new();
        match &corners {
            Some(cs) => {
                if has_pkl && cs.len() != records.len() {
                    meta.warnings.push(format!(
                        "{} frame {stem}: {} corner boxes but {} pickled objects",
                        folder.category.folder,
                        cs.len(),
                        records.len()
                    ));
                }
                for (k, c) in cs.iter().enumerate() {
                    let (b, resid) = box_from_corners(c);
                    if resid > self.opts.tolerance_m {
                        meta.warnings.push(format!(
                            "{} frame {stem} object {k}: corners are {resid:.3} m from a box (corner order?)",
                            folder.category.folder
                        ));
                    }
                    let rec = records.get(k);
                    if let Some(r) = rec {
                        self.cross_check(&b, r, &folder.category.folder, stem, k, &mut meta.warnings);
                    }
                    boxes.push((b, rec));
                }
            }
            None => {
                for r in &records {
                    boxes.push((r.to_box(self.opts.rotation, self.opts.location), Some(r)));
                }
            }
        }
        let rig = self.opts.calib.as_ref().map(Calib::rig);
        let size = (f64::from(self.opts.image_size.0), f64::from(self.opts.image_size.1));
        let objects = boxes
            .iter()
            .map(|(b, rec)| {
                let name = rec.map_or_else(|| CAR.to_string(), |r| r.type_name.to_ascii_lowercase());
                let mut o = match &rig {
                    Some(rig) => Object::from_lidar_box(&name, b, rig, Some(size), None),
                    None => Object::from_lidar_box(&name, b, &identity_rig(), None, None),
                };
                if let Some(r) = rec {
                    o.occlusion = r.occluded;
                    o.truncation = r.truncated;
                }
                o
            })
            .collect();
        meta.crashd = Some(CrashdFrameInfo { category: folder.category.clone(), twin: self.twin(i) });
        Ok(Frame { id: stem.clone(), points: pts.xyzi, objects, calib: self.opts.calib, meta })
    }

    /// Reads `lidar/<id>.bin` with the options' width; see [`CrashdOptions::check_point_width`] for the check of
    /// a size that fits 3 and 4 floats per point. The warning, when there is one, names the file.
    fn read_lidar(&self, path: &Path) -> Result<(crate::Points, Option<String>), IoError> {
        let pts = crate::read_points(path, &self.opts.bin)?;
        let n = pts.xyzi.len() + pts.dropped_non_finite;
        if !self.opts.check_point_width || self.opts.bin.point_width != 4 || n == 0 || n % 3 != 0 {
            return Ok((pts, None));
        }
        let Some(as4) = crate::points::implausible_points(&pts.xyzi, true) else { return Ok((pts, None)) };
        let opts3 = BinOptions { point_width: 3, ..self.opts.bin };
        let fits = "its size fits 3 and 4 floats per point (the format description does not say which)";
        match crate::read_points(path, &opts3) {
            Ok(p3) if crate::points::implausible_points(&p3.xyzi, false).is_none() => {
                let w = format!(
                    "{}: read as 3 floats per point (x, y, z; intensity 0): {fits}, and read as 4, {as4}",
                    path.display()
                );
                Ok((p3, Some(w)))
            }
            _ => {
                let w = format!(
                    "{}: {fits}; read as 4 although then {as4}, and 3 is no better (set CrashdOptions::bin.point_width)",
                    path.display()
                );
                Ok((pts, Some(w)))
            }
        }
    }

    fn cross_check(&self, b: &Box3, r: &CrashdRecord, folder: &str, stem: &str, k: usize, warnings: &mut Vec<String>) {
        let rots: &[RotationConvention] = match self.opts.rotation {
            RotationConvention::Auto => &[RotationConvention::KittiCamera, RotationConvention::LidarYaw],
            one => std::slice::from_ref(match one {
                RotationConvention::KittiCamera => &RotationConvention::KittiCamera,
                _ => &RotationConvention::LidarYaw,
            }),
        };
        let locs: &[LocationConvention] = match self.opts.location {
            LocationConvention::Auto => &[LocationConvention::Bottom, LocationConvention::Center],
            LocationConvention::Bottom => &[LocationConvention::Bottom],
            LocationConvention::Center => &[LocationConvention::Center],
        };
        let mut best = (f64::INFINITY, f64::INFINITY);
        for &rc in rots {
            for &lc in locs {
                let p = r.to_box(rc, lc);
                let dm = (p.center - b.center).norm().max((p.size - b.size).abs().max());
                let da = wrap_angle(p.yaw - b.yaw).abs();
                if dm.max(da) < best.0.max(best.1) {
                    best = (dm, da);
                }
            }
        }
        if best.0 > self.opts.tolerance_m || best.1 > self.opts.tolerance_rad {
            warnings.push(format!(
                "{folder} frame {stem} object {k}: corners and {INFOS_FILE} differ by {:.3} m / {:.4} rad",
                best.0, best.1
            ));
        }
    }
}

fn identity_rig() -> crate::CameraRig {
    Calib::nominal_kitti().rig()
}

fn is_damaged(c: &CrashdCategory) -> bool {
    matches!(c.damage, Damage::Linear | Damage::TBone)
}

/// Twins: a damaged and a clean frame with the same frame id in folders of the same class number; failing that,
/// where one of the two folders has no number, a pair of frames that are each other's only candidate (so links are
/// always both ways). A folder of unknown category takes no part.
fn link_twins(folders: &[ClassFolder], frames: &[(usize, String)]) -> Vec<Option<usize>> {
    // (is_clean, class number, canonical frame id) of each frame; None for unknown folders
    let keys: Vec<Option<(bool, Option<u32>, String)>> = frames
        .iter()
        .map(|(fi, stem)| {
            let c = &folders[*fi].category;
            (c.damage != Damage::Unknown).then(|| (c.damage == Damage::Clean, c.number, canon(stem)))
        })
        .collect();
    let mut by_number: HashMap<(u32, &str, bool), usize> = HashMap::new();
    let mut by_id: HashMap<&str, Vec<usize>> = HashMap::new();
    for (i, k) in keys.iter().enumerate() {
        let Some((clean, number, id)) = k else { continue };
        if let Some(n) = number {
            by_number.insert((*n, id.as_str(), *clean), i);
        }
        by_id.entry(id.as_str()).or_default().push(i);
    }
    let mut twins: Vec<Option<usize>> = keys
        .iter()
        .map(|k| {
            let (clean, number, id) = k.as_ref()?;
            by_number.get(&((*number)?, id.as_str(), !clean)).copied()
        })
        .collect();
    let candidates = |i: usize, twins: &[Option<usize>]| -> Vec<usize> {
        let Some((clean, number, id)) = &keys[i] else { return Vec::new() };
        let same_id = by_id.get(id.as_str()).map_or(&[][..], Vec::as_slice);
        same_id
            .iter()
            .copied()
            .filter(|&j| {
                twins[j].is_none()
                    && keys[j].as_ref().is_some_and(|(c, n, _)| c != clean && (number.is_none() || n.is_none()))
            })
            .collect()
    };
    let fallback: Vec<Option<usize>> = (0..frames.len())
        .map(|i| match candidates(i, &twins).as_slice() {
            [j] if twins[i].is_none() && candidates(*j, &twins) == [i] => Some(*j),
            _ => None,
        })
        .collect();
    for (t, f) in twins.iter_mut().zip(fallback) {
        *t = t.or(f);
    }
    twins
}

impl FrameSource for CrashdDir {
    fn len(&self) -> usize {
        self.frames.len()
    }
    fn id(&self, i: usize) -> Option<String> {
        self.frames.get(i).map(|(_, s)| s.clone())
    }
    fn load(&self, i: usize) -> Result<Frame, IoError> {
        self.load_frame(i)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn folder(name: &str) -> ClassFolder {
        let category = CrashdCategory::parse(name).unwrap_or_else(|| CrashdCategory::unknown(name));
        ClassFolder { dir: PathBuf::from(name), category, records: Ok(HashMap::new()) }
    }

    #[test]
    fn twins_by_number_then_by_a_unique_pair() {
        let folders: Vec<ClassFolder> =
            ["21_linear_unusual_hard", "04_tbone_normal_light", "clean_ex", "clean_ex04", "misc"]
                .into_iter()
                .map(folder)
                .collect();
        let frames: Vec<(usize, String)> =
            [(0, "5"), (2, "5"), (1, "7"), (3, "000007"), (2, "7"), (0, "9"), (1, "9"), (2, "9"), (4, "5"), (0, "11")]
                .into_iter()
                .map(|(f, s)| (f, s.to_string()))
                .collect();
        let t = link_twins(&folders, &frames);
        // 21/5 <-> clean_ex/5 (no number: the only pair); 04/7 <-> clean_ex04/000007 (same number, canonical id)
        assert_eq!((t[0], t[1], t[2], t[3]), (Some(1), Some(0), Some(3), Some(2)));
        // clean_ex/7: its only candidate 04/7 is taken by number
        assert_eq!(t[4], None);
        // clean_ex/9 has two candidates: nobody links
        assert_eq!((t[5], t[6], t[7]), (None, None, None));
        // unknown folders and lone frames stay unlinked
        assert_eq!((t[8], t[9]), (None, None));
    }
}
