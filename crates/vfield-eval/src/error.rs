//! `EvalError`: what can go wrong evaluating (bad input files, inputs that do not fit the requested evaluation,
//! failing writes), each naming the file or frame concerned.

use std::path::PathBuf;

/// An evaluation error.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EvalError {
    /// A label, prediction or split file could not be read or parsed (the inner error names file:line).
    #[error(transparent)]
    Io(#[from] crashd_io::IoError),
    /// A directory could not be listed.
    #[error("{}: {source}", path.display())]
    Dir {
        /// The directory.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A split file names a frame without a ground-truth label file.
    #[error("{}:{line}: frame {id:?} has no ground-truth file {}", split.display(), gt.display())]
    SplitFrameMissing {
        /// The split file.
        split: PathBuf,
        /// 1-based line.
        line: usize,
        /// The frame id.
        id: String,
        /// The label file that should exist.
        gt: PathBuf,
    },
    /// `--gt` names no folder of ground-truth label files that can be understood (the message says what to give).
    #[error("--gt {}: {msg}", path.display())]
    GroundTruth {
        /// The path given.
        path: PathBuf,
        /// What is wrong, and the path to give instead where there is one.
        msg: String,
    },
    /// There is no frame to evaluate.
    #[error("{}: {what}: nothing to evaluate", path.display())]
    NoFrames {
        /// The split file (or folder) that has none.
        path: PathBuf,
        /// Why.
        what: String,
    },
    /// Not one evaluated frame has a prediction file: the predictions are elsewhere or for other frame ids.
    #[error(
        "{}: no prediction file for any of the {frames} frames ({files} *.txt file(s) there{}): wrong folder, or \
         predictions for other frames? (A detector that finds nothing still writes an empty ID.txt per frame.)",
        pred_dir.display(),
        example.as_ref().map(|e| format!(", e.g. {e}.txt without ground truth")).unwrap_or_default()
    )]
    NoPredictions {
        /// The prediction folder.
        pred_dir: PathBuf,
        /// Frames evaluated.
        frames: usize,
        /// Prediction files in the folder.
        files: usize,
        /// A prediction id without ground truth, if any.
        example: Option<String>,
    },
    /// The evaluation needs 2D boxes (2D / AOS metric, easy / moderate / hard) but an object has none.
    #[error(
        "frame {frame:?}, {side} object {index}: no 2D box, but {needed} needs one (use the \"all\" difficulty and range bins, BEV and 3D only)"
    )]
    No2dBox {
        /// Frame id.
        frame: String,
        /// `ground-truth` or `prediction`.
        side: &'static str,
        /// Index of the object in its frame.
        index: usize,
        /// What needed it.
        needed: String,
    },
    /// Two frame lists that must pair up (clean / deformed for ASR) do not.
    #[error("frames do not pair up: {0}")]
    Pairing(String),
    /// The configuration is unusable.
    #[error("invalid evaluation config: {0}")]
    Config(String),
    /// Writing an output failed.
    #[error("{}: {msg}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// What failed.
        msg: String,
    },
}
