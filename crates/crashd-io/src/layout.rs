//! Layout detection: which of the readers a folder is for (KITTI, CrashD, Waymo in KITTI format), and opening it
//! with default options behind the [`FrameSource`] seam.

use std::path::{Path, PathBuf};

use crate::crashd::{CrashdDir, CrashdOptions, class_folders, is_class_folder};
use crate::inspect::Warning;
use crate::kitti::{KittiDir, KittiOptions};
use crate::waymo::{WaymoDir, WaymoOptions};
use crate::{FrameSource, IoError};

/// A dataset layout this crate reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum Layout {
    /// KITTI object (`training/velodyne`, `label_2`, `calib`...).
    #[serde(rename = "kitti")]
    Kitti,
    /// CrashD native (class folders with `lidar/`, `anno/`, the info pickle).
    #[serde(rename = "crashd")]
    Crashd,
    /// Waymo in the KITTI-format conversion (6 floats per point).
    #[serde(rename = "waymo-kitti")]
    WaymoKitti,
}

impl Layout {
    /// The name used in reports: `kitti`, `crashd`, `waymo-kitti`.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Kitti => "kitti",
            Self::Crashd => "crashd",
            Self::WaymoKitti => "waymo-kitti",
        }
    }
}

fn has_waymo_infos(root: &Path) -> bool {
    std::fs::read_dir(root).is_ok_and(|rd| {
        rd.filter_map(Result::ok)
            .any(|e| e.file_name().to_str().is_some_and(|n| n.starts_with("waymo_infos_") && n.ends_with(".pkl")))
    })
}

/// Detects the layout of `path`: CrashD when it is a class folder or holds class folders (directly or one folder
/// down: [`crate::crashd::class_folders`]); Waymo-in-KITTI when it
/// has `velodyne/` (directly or under `training/`) and Waymo info pickles, `label_0` / `label_all`, or `image_0`
/// without `image_2`; KITTI when it has `velodyne/` otherwise.
///
/// # Errors
/// [`IoError::Missing`] when `path` does not exist; [`IoError::Structure`] when it matches no layout.
pub fn detect_layout(path: &Path) -> Result<Layout, IoError> {
    if !path.exists() {
        return Err(IoError::Missing { path: path.to_path_buf(), what: "dataset folder".to_string() });
    }
    if is_class_folder(path) {
        return Ok(Layout::Crashd);
    }
    let frames = if path.join("velodyne").is_dir() { path.to_path_buf() } else { path.join("training") };
    if frames.join("velodyne").is_dir() {
        let waymo = has_waymo_infos(path)
            || frames.join("label_0").is_dir()
            || frames.join("label_all").is_dir()
            || (frames.join("image_0").is_dir() && !frames.join("image_2").is_dir());
        return Ok(if waymo { Layout::WaymoKitti } else { Layout::Kitti });
    }
    if class_folders(path).is_ok_and(|d| !d.is_empty()) {
        return Ok(Layout::Crashd);
    }
    Err(IoError::structure(
        path,
        "no known layout: expected velodyne/ (KITTI, Waymo-in-KITTI-format) or CrashD class folders",
    ))
}

/// A source opened with default options, plus the problems found while opening (CrashD).
#[derive(Debug)]
pub struct Opened {
    /// The layout.
    pub layout: Layout,
    /// The frames.
    pub source: Box<dyn FrameSource>,
    /// Problems found while opening that do not stop it (unreadable CrashD info pickles...).
    pub problems: Vec<IoError>,
    /// Non-fatal findings of the open: the dataset's completeness first ([`crate::manifest::completeness_warnings`]),
    /// then the reader's (CrashD: a folder name that is not a class, a folder without its pickle).
    pub warnings: Vec<Warning>,
    /// For CrashD: per frame, the class folder name (frame ids repeat across folders).
    pub folder_of: Option<Vec<String>>,
}

impl std::fmt::Debug for dyn FrameSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "FrameSource({} frames)", self.len())
    }
}

/// Opens `path` with the reader of `layout` and default options.
///
/// # Errors
/// The reader's open error.
pub fn open_layout(path: &Path, layout: Layout) -> Result<Opened, IoError> {
    open_layout_split(path, layout, None)
}

/// How [`open_with`] opens a dataset.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct OpenOptions {
    /// `ImageSets/<split>.txt` (a name, or a path to a split file), for the layouts that have splits (KITTI, Waymo
    /// in KITTI format); `None`: every frame.
    pub split: Option<String>,
    /// A KITTI frame without labels or calibration is an error (training), not a warning
    /// ([`KittiOptions::require_annotations`]).
    pub require_annotations: bool,
    /// The paper's transfer protocol for KITTI-trained detectors on Waymo data
    /// ([`crate::waymo::TransferTransform`]: crop, ground lowered), applied as each frame is loaded. Only a Waymo
    /// KITTI-format folder takes it; asked of another layout it is an [`IoError::Structure`].
    pub transfer: Option<crate::waymo::TransferTransform>,
}

/// [`open_layout`] restricted to a split.
///
/// # Errors
/// As [`open_layout_with`].
pub fn open_layout_split(path: &Path, layout: Layout, split: Option<&str>) -> Result<Opened, IoError> {
    open_layout_with(path, layout, &OpenOptions { split: split.map(str::to_string), ..OpenOptions::default() })
}

/// Opens `path` with the reader of `layout` and `opts`.
///
/// # Errors
/// The reader's open error; [`IoError::Structure`] for a split asked of a CrashD folder, which has none.
pub fn open_layout_with(path: &Path, layout: Layout, opts: &OpenOptions) -> Result<Opened, IoError> {
    let split = opts.split.clone();
    if opts.transfer.is_some() && layout != Layout::WaymoKitti {
        return Err(IoError::structure(
            path,
            format!(
                "is a {} folder: the transfer transform (crop, ground lowered by 1.6 m) is the protocol of Waymo \
                 data in KITTI format",
                layout.name()
            ),
        ));
    }
    let opened = match layout {
        Layout::Kitti => Opened {
            layout,
            source: Box::new(KittiDir::open(
                path,
                KittiOptions { split, require_annotations: opts.require_annotations, ..KittiOptions::default() },
            )?),
            problems: Vec::new(),
            warnings: Vec::new(),
            folder_of: None,
        },
        Layout::WaymoKitti => Opened {
            layout,
            source: Box::new(WaymoDir::open(
                path,
                WaymoOptions { split, transfer: opts.transfer, ..WaymoOptions::default() },
            )?),
            problems: Vec::new(),
            warnings: Vec::new(),
            folder_of: None,
        },
        Layout::Crashd if split.is_some() => {
            return Err(IoError::structure(
                path,
                format!("a CrashD folder has no splits (asked for `{}`); give no split", split.unwrap_or_default()),
            ));
        }
        Layout::Crashd => opened_crashd(CrashdDir::open(path, CrashdOptions::default())?),
    };
    Ok(with_completeness(opened, std::slice::from_ref(&path.to_path_buf())))
}

/// Puts the completeness findings of the dataset folders ([`crate::manifest::completeness_warnings`]: an
/// unfinished or changed `vfield sim` set, temporary files of a killed writer) before the reader's own warnings.
fn with_completeness(mut opened: Opened, paths: &[PathBuf]) -> Opened {
    let mut warnings: Vec<Warning> = paths.iter().flat_map(|p| crate::manifest::completeness_warnings(p)).collect();
    warnings.dedup();
    warnings.append(&mut opened.warnings);
    opened.warnings = warnings;
    opened
}

fn opened_crashd(mut dir: CrashdDir) -> Opened {
    let problems = dir.take_problems();
    let warnings = dir.take_warnings();
    let folder_of =
        (0..dir.len()).map(|i| dir.frame_key(i).map(|(f, _)| f.category.folder.clone()).unwrap_or_default()).collect();
    Opened { layout: Layout::Crashd, source: Box::new(dir), problems, warnings, folder_of: Some(folder_of) }
}

/// Opens one dataset folder ([`open_any`]) or several CrashD roots as one dataset (CrashD's two downloads, each
/// perhaps under an extra top folder: [`CrashdDir::open_roots`]); what `vfield inspect PATH...` opens.
///
/// # Errors
/// As [`open_any`]; [`IoError::Missing`] for an empty list; [`IoError::Structure`] when several paths are given
/// and one of them is not CrashD (only CrashD comes in parts).
pub fn open_roots(paths: &[PathBuf]) -> Result<Opened, IoError> {
    match paths {
        [] => Err(IoError::Missing { path: PathBuf::new(), what: "a dataset folder (none given)".to_string() }),
        [one] => open_any(one),
        several => {
            for p in several {
                let layout = detect_layout(p)?;
                if layout != Layout::Crashd {
                    return Err(IoError::structure(
                        p,
                        format!(
                            "is a {} folder: several folders are read together only as CrashD roots (its two \
                             downloads)",
                            layout.name()
                        ),
                    ));
                }
            }
            Ok(with_completeness(opened_crashd(CrashdDir::open_roots(several, CrashdOptions::default())?), several))
        }
    }
}

/// [`detect_layout`] then [`open_layout`].
///
/// # Errors
/// As both.
pub fn open_any(path: &Path) -> Result<Opened, IoError> {
    open_layout(path, detect_layout(path)?)
}

/// [`detect_layout`] then [`open_layout_split`].
///
/// # Errors
/// As both.
pub fn open_split(path: &Path, split: Option<&str>) -> Result<Opened, IoError> {
    open_layout_split(path, detect_layout(path)?, split)
}

/// [`detect_layout`] then [`open_layout_with`]: what `vfield train`, `predict`, `learn` and `attack` open.
///
/// # Errors
/// As both.
pub fn open_with(path: &Path, opts: &OpenOptions) -> Result<Opened, IoError> {
    open_layout_with(path, detect_layout(path)?, opts)
}
