//! KITTI-format directories (a ground-truth `label_2` folder, or the KITTI folder above it, and a predictions
//! folder, as OpenPCDet and mmdetection3d write them) -> [`EvalFrame`]s. Frames are the ground-truth ids (or a
//! split file's); no frame, or no prediction file for any frame, is an error; a missing prediction file means no
//! detections and is counted, a prediction without ground truth is counted; a malformed line is an error naming
//! file:line.

use std::path::{Path, PathBuf};

use rayon::prelude::*;

use crate::error::EvalError;
use crate::object::{EvalFrame, EvalObject};

/// Whether the 2D boxes of the files are used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TwoD {
    /// Use them when some non-DontCare ground truth has a box of positive height (KITTI), not when every box is
    /// empty (converted CrashD / simulator sets write zeros).
    #[default]
    Auto,
    /// Always use them.
    Yes,
    /// Never.
    No,
}

/// The frames of a directory pair and what was missing.
#[derive(Debug, Clone, PartialEq)]
pub struct Loaded {
    /// Frames in id order (the split's order when a split is given).
    pub frames: Vec<EvalFrame>,
    /// Ids whose prediction file is missing (evaluated as frames without detections).
    pub missing_predictions: Vec<String>,
    /// Ids of prediction files without a ground-truth label file (not evaluated: there is nothing to match them
    /// with). Prediction files of labelled frames outside the split are not listed.
    pub predictions_without_gt: Vec<String>,
    /// Whether 2D boxes are used.
    pub with_2d: bool,
    /// Where the ground truth was read ([`resolve_gt_dir`]).
    pub gt: GtDir,
    /// The split file read, when one was given.
    pub split: Option<PathBuf>,
    /// Non-fatal findings: the completeness of the ground truth's dataset
    /// ([`crashd_io::manifest::completeness_warnings`]), temporary files of a killed writer among the predictions.
    pub warnings: Vec<String>,
}

/// The ground-truth label folder that `--gt` names, as [`resolve_gt_dir`] understood it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GtDir {
    /// The folder of `ID.txt` label files.
    pub labels: PathBuf,
    /// The dataset root above it (the folder holding `ImageSets/`), where there is one: split names are looked up
    /// in its `ImageSets/`.
    pub root: Option<PathBuf>,
    /// How a dataset folder was understood (`None` when `--gt` was the label folder itself).
    pub note: Option<String>,
}

/// The folder holding `ImageSets/` above a label folder (`root/training/label_2`, or `root/label_2`).
fn dataset_root_of(labels: &Path) -> Option<PathBuf> {
    labels.ancestors().skip(1).take(2).find(|d| d.join("ImageSets").is_dir()).map(Path::to_path_buf)
}

/// What `--gt` means: a folder of `ID.txt` label files as it is; a KITTI frames folder (`training/`, holding
/// `label_2/`) or dataset root (holding `training/label_2/`) is understood as its `label_2/`. Anything else is
/// refused with the path to give instead where there is one.
///
/// # Errors
/// [`EvalError::GroundTruth`] for a missing path, a file, a dataset folder whose ground truth this does not
/// guess (Waymo's `label_0` / `label_all`, the simulator's CrashD set) or that has none (a test split), and for a
/// folder without label files (an empty folder); [`EvalError::Io`] when a folder cannot be listed.
pub fn resolve_gt_dir(gt: &Path) -> Result<GtDir, EvalError> {
    let refuse = |msg: String| EvalError::GroundTruth { path: gt.to_path_buf(), msg };
    if !gt.exists() {
        return Err(refuse("no such folder".to_string()));
    }
    if !gt.is_dir() {
        return Err(refuse("is a file; give the folder of ground-truth label files (KITTI label_2/)".to_string()));
    }
    if !crashd_io::kitti::list_stems(gt, "txt")?.is_empty() {
        return Ok(GtDir { labels: gt.to_path_buf(), root: dataset_root_of(gt), note: None });
    }
    for (sub, what) in [("label_2", "a KITTI frames folder"), ("training/label_2", "a KITTI dataset root")] {
        let labels = gt.join(sub);
        if labels.is_dir() {
            if crashd_io::kitti::list_stems(&labels, "txt")?.is_empty() {
                return Err(refuse(format!("{} holds no label files (*.txt)", labels.display())));
            }
            let note = format!("{} is {what}: ground truth from {}", gt.display(), labels.display());
            let root = dataset_root_of(&labels);
            return Ok(GtDir { labels, root, note: Some(note) });
        }
    }
    for (sub, hint) in [
        ("kitti/training/label_2", " (the KITTI layout of a `vfield sim crashd` set; add --no-2d, docs/SIM.md)"),
        ("training/label_0", " (Waymo in KITTI format: label_0 is the front camera's, label_all every camera's)"),
        ("training/label_all", ""),
        ("label_0", " (Waymo in KITTI format: label_0 is the front camera's, label_all every camera's)"),
        ("label_all", ""),
    ] {
        let labels = gt.join(sub);
        if labels.is_dir() {
            return Err(refuse(format!("holds no label files itself; give --gt {}{hint}", labels.display())));
        }
    }
    if ["velodyne", "training/velodyne", "testing/velodyne"].iter().any(|v| gt.join(v).is_dir()) {
        return Err(refuse(
            "a KITTI folder without label_2/: it has no ground truth (a test split?); give the label_2/ folder of \
             labelled frames"
                .to_string(),
        ));
    }
    Err(refuse(
        "no ground-truth label files (*.txt) in it: give the KITTI label_2/ folder (one ID.txt per frame) or the \
         dataset root above it"
            .to_string(),
    ))
}

/// The split file `--split` names: the path as given when it is a file; else, for a bare name such as `val`
/// (or `val.txt`), `ImageSets/<name>.txt` of the dataset root when there is one (what `vfield train` and
/// `vfield predict` take); else the path as given (reading it reports it missing).
#[must_use]
pub fn resolve_split(split: &Path, root: Option<&Path>) -> PathBuf {
    if split.is_file() {
        return split.to_path_buf();
    }
    let bare = split.components().count() == 1;
    if let (true, Some(root), Some(name)) = (bare, root, split.to_str()) {
        let file = if name.ends_with(".txt") { name.to_string() } else { format!("{name}.txt") };
        let candidate = root.join("ImageSets").join(file);
        if candidate.is_file() {
            return candidate;
        }
    }
    split.to_path_buf()
}

/// Reads the ground truth of `gt_dir` ([`resolve_gt_dir`]: a label folder, or a KITTI frames folder or dataset
/// root) and the predictions of `pred_dir` for the split's ids (all ground-truth ids when `split` is `None`;
/// [`resolve_split`]), in parallel.
///
/// # Errors
/// As [`resolve_gt_dir`]; [`EvalError::NoFrames`] for a split that lists no id; [`EvalError::SplitFrameMissing`]
/// for a split id without a label file; [`EvalError::Io`] for an unreadable or malformed file (naming file:line;
/// split files are read by [`crashd_io::kitti::read_split_lines`], which also refuses a repeated id, naming both
/// lines); [`EvalError::Dir`] for a missing prediction directory; [`EvalError::NoPredictions`] when not one
/// frame has a prediction file (a detector that finds nothing still writes an empty file per frame).
pub fn load_kitti_dirs(gt_dir: &Path, pred_dir: &Path, split: Option<&Path>, two_d: TwoD) -> Result<Loaded, EvalError> {
    load_kitti_dirs_with(gt_dir, pred_dir, split, two_d, None)
}

/// The calibration folder beside a label folder (`training/label_0` -> `training/calib`).
fn calib_dir_of(labels: &Path) -> PathBuf {
    labels.parent().map_or_else(|| PathBuf::from("calib"), |p| p.join("calib"))
}

/// Keeps the objects of one frame that the transfer transform keeps: `DontCare` always, every other object when
/// the centre of its LiDAR box (its camera box through the frame's calibration) lies in the crop.
fn keep_in_transfer_crop(
    objects: Vec<crashd_io::Object>,
    calib: &crashd_io::Calib,
    transfer: &crashd_io::waymo::TransferTransform,
) -> Vec<crashd_io::Object> {
    let rig = calib.rig();
    objects
        .into_iter()
        .filter(|o| {
            o.class_name == crate::object::DONT_CARE || {
                let b = rig.velo_from_camera_box(&o.camera_box);
                transfer.keeps(b.center.x, b.center.y)
            }
        })
        .collect()
}

/// [`load_kitti_dirs`], and with `transfer` the paper's transfer protocol for Waymo data: ground truth and
/// predictions are restricted to the objects whose LiDAR box centre lies in the transform's crop (x in [0, 70] m,
/// |y| <= 40 m by default), each frame's calibration read from the `calib/` folder beside the label folder
/// (`training/label_0` -> `training/calib`). The crop is the region the transformed input covers: a car outside
/// it is neither missed nor found.
///
/// # Errors
/// As [`load_kitti_dirs`]; [`EvalError::Io`] for a missing or malformed calibration file when `transfer` is set.
pub fn load_kitti_dirs_with(
    gt_dir: &Path,
    pred_dir: &Path,
    split: Option<&Path>,
    two_d: TwoD,
    transfer: Option<&crashd_io::waymo::TransferTransform>,
) -> Result<Loaded, EvalError> {
    let gt = resolve_gt_dir(gt_dir)?;
    let labels = gt.labels.clone();
    let gt_ids = crashd_io::kitti::list_stems(&labels, "txt")?;
    let split = split.map(|s| resolve_split(s, gt.root.as_deref()));
    let ids: Vec<String> = match &split {
        Some(s) => {
            let lines = crashd_io::kitti::read_split_lines(s)?;
            if lines.is_empty() {
                return Err(EvalError::NoFrames { path: s.clone(), what: "the split file lists no frame id".into() });
            }
            for (line, id) in &lines {
                let gt = labels.join(format!("{id}.txt"));
                if !gt.is_file() {
                    return Err(EvalError::SplitFrameMissing { split: s.clone(), line: *line, id: id.clone(), gt });
                }
            }
            lines.into_iter().map(|(_, id)| id).collect()
        }
        None => gt_ids.clone(),
    };
    if !pred_dir.is_dir() {
        return Err(EvalError::Dir {
            path: pred_dir.to_path_buf(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "prediction directory not found"),
        });
    }
    let pred_ids = crashd_io::kitti::list_stems(pred_dir, "txt")?;
    let gt_set: std::collections::BTreeSet<&str> = gt_ids.iter().map(String::as_str).collect();
    let predictions_without_gt: Vec<String> =
        pred_ids.iter().filter(|id| !gt_set.contains(id.as_str())).cloned().collect();
    type Raw = (String, Vec<crashd_io::Object>, Option<Vec<crashd_io::Object>>);
    let raw: Vec<Raw> = ids
        .par_iter()
        .map(|id| {
            let mut gt = crashd_io::read_label_file(&labels.join(format!("{id}.txt")))?;
            let pred_path: PathBuf = pred_dir.join(format!("{id}.txt"));
            let mut dt = if pred_path.is_file() { Some(crashd_io::read_label_file(&pred_path)?) } else { None };
            if let Some(t) = transfer {
                let calib = crashd_io::read_calib_file(&calib_dir_of(&labels).join(format!("{id}.txt")))?;
                gt = keep_in_transfer_crop(gt, &calib, t);
                dt = dt.map(|d| keep_in_transfer_crop(d, &calib, t));
            }
            Ok((id.clone(), gt, dt))
        })
        .collect::<Result<_, EvalError>>()?;
    if raw.iter().all(|r| r.2.is_none()) {
        return Err(EvalError::NoPredictions {
            pred_dir: pred_dir.to_path_buf(),
            frames: raw.len(),
            files: pred_ids.len(),
            example: predictions_without_gt.first().cloned(),
        });
    }
    let with_2d = match two_d {
        TwoD::Yes => true,
        TwoD::No => false,
        TwoD::Auto => {
            raw.iter().flat_map(|r| &r.1).any(|o| o.class_name != crate::object::DONT_CARE && o.bbox2d[3] > o.bbox2d[1])
        }
    };
    let mut missing_predictions = Vec::new();
    let frames = raw
        .into_iter()
        .map(|(id, gt, dt)| {
            if dt.is_none() {
                missing_predictions.push(id.clone());
            }
            EvalFrame {
                gt: gt.iter().map(|o| EvalObject::from_label(o, with_2d)).collect(),
                dt: dt.unwrap_or_default().iter().map(|o| EvalObject::from_label(o, with_2d)).collect(),
                id,
                groups: Vec::new(),
            }
        })
        .collect();
    let mut warnings: Vec<String> = crashd_io::manifest::completeness_warnings(&labels)
        .into_iter()
        .map(|w| format!("{}: {}", w.frame, w.warning))
        .collect();
    let temp = crashd_io::atomic::find_temp_files(pred_dir, 0);
    if let Some(first) = temp.first() {
        warnings.push(format!(
            "{}: {} temporary file(s) of an interrupted write, e.g. {}: the predictions may be incomplete",
            pred_dir.display(),
            temp.len(),
            first.display()
        ));
    }
    Ok(Loaded { frames, missing_predictions, predictions_without_gt, with_2d, gt, split, warnings })
}

#[cfg(test)]
mod tests {
    use super::*;

    const CAR: &str = "Car 0.00 0 -1.58 587.0 173.3 614.1 200.1 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59\n";

    #[test]
    fn split_lines_and_repeats_come_from_crashd_io() {
        let tmp = tempfile::tempdir().unwrap();
        let (gt, dt) = (tmp.path().join("gt"), tmp.path().join("dt"));
        std::fs::create_dir_all(&gt).unwrap();
        std::fs::create_dir_all(&dt).unwrap();
        std::fs::write(gt.join("000000.txt"), CAR).unwrap();
        std::fs::write(gt.join("000001.txt"), CAR).unwrap();
        std::fs::write(dt.join("000000.txt"), "").unwrap();
        // no split: the label files' stems, sorted
        let all = load_kitti_dirs(&gt, &dt, None, TwoD::Auto).unwrap();
        assert_eq!(all.frames.iter().map(|f| f.id.as_str()).collect::<Vec<_>>(), ["000000", "000001"]);
        assert_eq!(all.missing_predictions, ["000001"]);
        // the split's own line numbers, blank lines included
        let split = tmp.path().join("split.txt");
        std::fs::write(&split, "000001\n\n 000009 \n").unwrap();
        let e = load_kitti_dirs(&gt, &dt, Some(&split), TwoD::Auto).unwrap_err();
        assert!(matches!(&e, EvalError::SplitFrameMissing { line: 3, id, .. } if id == "000009"), "{e:?}");
        // a repeated id is refused, naming both lines
        std::fs::write(&split, "000001\n000000\n000001\n").unwrap();
        let e = load_kitti_dirs(&gt, &dt, Some(&split), TwoD::Auto).unwrap_err().to_string();
        assert!(e.contains("split.txt:3:1") && e.contains("repeats line 1"), "{e}");
        // an empty split (blank lines only) is nothing to evaluate
        std::fs::write(&split, "\n  \n").unwrap();
        let e = load_kitti_dirs(&gt, &dt, Some(&split), TwoD::Auto).unwrap_err();
        assert!(matches!(&e, EvalError::NoFrames { path, .. } if *path == split), "{e:?}");
    }

    /// A KITTI dataset root `root/{training/label_2, ImageSets/val.txt}` with labels for `ids`.
    fn kitti_root(root: &Path, ids: &[&str]) -> PathBuf {
        let labels = root.join("training/label_2");
        std::fs::create_dir_all(&labels).unwrap();
        std::fs::create_dir_all(root.join("ImageSets")).unwrap();
        for id in ids {
            std::fs::write(labels.join(format!("{id}.txt")), CAR).unwrap();
        }
        std::fs::write(root.join("ImageSets/val.txt"), ids[..1].join("\n")).unwrap();
        labels
    }

    #[track_caller]
    fn check_gt(gt: &Path, expected: Result<&Path, &str>) {
        match (resolve_gt_dir(gt), expected) {
            (Ok(d), Ok(labels)) => assert_eq!(d.labels, labels),
            (Err(e), Err(msg)) => assert!(e.to_string().contains(msg), "{e}"),
            (got, want) => panic!("{}: {got:?}, expected {want:?}", gt.display()),
        }
    }

    #[test]
    fn gt_may_be_the_dataset_root_or_its_frames_folder() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path().join("kitti");
        let labels = kitti_root(&root, &["000000", "000001"]);
        check_gt(&labels, Ok(&labels));
        check_gt(&root.join("training"), Ok(&labels));
        check_gt(&root, Ok(&labels));
        let d = resolve_gt_dir(&root).unwrap();
        assert_eq!(d.root.as_deref(), Some(root.as_path()));
        assert!(d.note.unwrap().contains("is a KITTI dataset root: ground truth from"));
        assert_eq!(resolve_gt_dir(&labels).unwrap().root.as_deref(), Some(root.as_path()));
        // what is refused, and what to give instead
        let empty = tmp.path().join("empty");
        std::fs::create_dir_all(&empty).unwrap();
        check_gt(&empty, Err("no ground-truth label files (*.txt) in it"));
        check_gt(&tmp.path().join("absent"), Err("no such folder"));
        check_gt(&labels.join("000000.txt"), Err("is a file"));
        let test_split = tmp.path().join("test");
        std::fs::create_dir_all(test_split.join("testing/velodyne")).unwrap();
        check_gt(&test_split, Err("without label_2/: it has no ground truth"));
        let sim_crashd = tmp.path().join("simc");
        kitti_root(&sim_crashd.join("kitti"), &["000000"]);
        let want = format!("give --gt {}", sim_crashd.join("kitti/training/label_2").display());
        check_gt(&sim_crashd, Err(&want));
        let no_labels = tmp.path().join("nolabels");
        std::fs::create_dir_all(no_labels.join("training/label_2")).unwrap();
        check_gt(&no_labels, Err("label_2 holds no label files"));
        // a split name is looked up in the root's ImageSets/
        assert_eq!(resolve_split(Path::new("val"), Some(&root)), root.join("ImageSets/val.txt"));
        assert_eq!(resolve_split(Path::new("val.txt"), Some(&root)), root.join("ImageSets/val.txt"));
        assert_eq!(resolve_split(Path::new("train"), Some(&root)), Path::new("train"));
        assert_eq!(resolve_split(Path::new("val"), None), Path::new("val"));
    }

    #[test]
    fn predictions_without_ground_truth_are_counted_and_none_at_all_is_an_error() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path().join("kitti");
        kitti_root(&root, &["000000", "000001", "000002"]);
        let dt = tmp.path().join("dt");
        std::fs::create_dir_all(&dt).unwrap();
        // only predictions for frames that have no ground truth: wrong folder or other ids
        for id in ["0", "1"] {
            std::fs::write(dt.join(format!("{id}.txt")), "").unwrap();
        }
        let e = load_kitti_dirs(&root, &dt, None, TwoD::Auto).unwrap_err();
        assert!(
            matches!(&e, EvalError::NoPredictions { frames: 3, files: 2, example: Some(x), .. } if x == "0"),
            "{e:?}"
        );
        assert!(e.to_string().contains("e.g. 0.txt without ground truth"), "{e}");
        // one matching file: evaluated, the two others counted
        std::fs::write(dt.join("000000.txt"), "").unwrap();
        std::fs::write(dt.join(".000001.txt.tmp.5.0"), "").unwrap();
        let l = load_kitti_dirs(&root, &dt, Some(Path::new("val")), TwoD::Auto).unwrap();
        assert_eq!(l.split.as_deref(), Some(root.join("ImageSets/val.txt").as_path()));
        assert_eq!(l.frames.len(), 1);
        assert_eq!(l.predictions_without_gt, ["0", "1"]);
        assert!(l.missing_predictions.is_empty());
        assert!(l.warnings.iter().any(|w| w.contains("1 temporary file(s)")), "{:?}", l.warnings);
        let all = load_kitti_dirs(&root, &dt, None, TwoD::Auto).unwrap();
        assert_eq!((all.frames.len(), all.missing_predictions.len()), (3, 2));
    }
}
