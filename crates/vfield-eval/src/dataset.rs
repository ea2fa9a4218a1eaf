//! KITTI-format directories (a ground-truth `label_2` folder and a predictions folder, as OpenPCDet and
//! mmdetection3d write them) -> [`EvalFrame`]s. Frames are the ground-truth ids (or a split file's); a missing
//! prediction file means no detections and is counted; a malformed line is an error naming file:line.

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
    /// Whether 2D boxes are used.
    pub with_2d: bool,
}

/// Reads the ground truth of `gt_dir` and the predictions of `pred_dir` for the split's ids (all ground-truth
/// ids when `split` is `None`), in parallel.
///
/// # Errors
/// [`EvalError::SplitFrameMissing`] for a split id without a label file, [`EvalError::Io`] for an unreadable or
/// malformed file (naming file:line; split files are read by [`crashd_io::kitti::read_split_lines`], which also
/// refuses a repeated id) or an unlistable ground-truth directory, [`EvalError::Dir`] for a missing prediction
/// directory.
pub fn load_kitti_dirs(gt_dir: &Path, pred_dir: &Path, split: Option<&Path>, two_d: TwoD) -> Result<Loaded, EvalError> {
    let ids = match split {
        Some(s) => {
            let lines = crashd_io::kitti::read_split_lines(s)?;
            for (line, id) in &lines {
                let gt = gt_dir.join(format!("{id}.txt"));
                if !gt.is_file() {
                    return Err(EvalError::SplitFrameMissing {
                        split: s.to_path_buf(),
                        line: *line,
                        id: id.clone(),
                        gt,
                    });
                }
            }
            lines.into_iter().map(|(_, id)| id).collect()
        }
        None => crashd_io::kitti::list_stems(gt_dir, "txt")?,
    };
    if !pred_dir.is_dir() {
        return Err(EvalError::Dir {
            path: pred_dir.to_path_buf(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "prediction directory not found"),
        });
    }
    type Raw = (String, Vec<crashd_io::Object>, Option<Vec<crashd_io::Object>>);
    let raw: Vec<Raw> = ids
        .par_iter()
        .map(|id| {
            let gt = crashd_io::read_label_file(&gt_dir.join(format!("{id}.txt")))?;
            let pred_path: PathBuf = pred_dir.join(format!("{id}.txt"));
            let dt = if pred_path.is_file() { Some(crashd_io::read_label_file(&pred_path)?) } else { None };
            Ok((id.clone(), gt, dt))
        })
        .collect::<Result<_, EvalError>>()?;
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
    Ok(Loaded { frames, missing_predictions, with_2d })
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
    }
}
