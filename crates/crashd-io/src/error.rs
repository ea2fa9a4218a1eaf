//! `IoError`: every way a dataset file can be wrong, each naming the file and the place in it.
//! Parsers return these; nothing in this crate panics on input data.

use std::path::{Path, PathBuf};

/// An error reading or writing a dataset file. Every variant names the file; text formats add the 1-based line
/// and column, binary formats the byte offset.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum IoError {
    /// The operating system refused (missing file, permission, disk full...).
    #[error("{}: {source}", path.display())]
    Os {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A required file is absent.
    #[error("{}: missing file ({what})", path.display())]
    Missing {
        /// The file that should exist.
        path: PathBuf,
        /// What it would have held.
        what: String,
    },
    /// A text line has the wrong number of columns.
    #[error("{}:{line}: expected {expected} columns, found {found}", path.display())]
    Columns {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// What the format allows, e.g. "15 or 16".
        expected: String,
        /// Columns found.
        found: usize,
    },
    /// A text field is not a (finite, where required) number, or not an integer where one is required.
    #[error("{}:{line}:{column}: {msg}: {text:?}", path.display())]
    Number {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// 1-based column (characters).
        column: usize,
        /// The offending text.
        text: String,
        /// What was expected.
        msg: String,
    },
    /// A calibration file lacks a required key.
    #[error("{}: calibration key {key:?} missing", path.display())]
    MissingKey {
        /// The file.
        path: PathBuf,
        /// The key, e.g. `Tr_velo_to_cam`.
        key: String,
    },
    /// A text-format error that is not about one number (duplicate key, bad id...).
    #[error("{}:{line}:{column}: {msg}", path.display())]
    Text {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// What is wrong.
        msg: String,
    },
    /// A point-cloud file whose size is not a whole number of points.
    #[error("{}: size {len} bytes is not a multiple of the point size {point_bytes} bytes", path.display())]
    BinSize {
        /// The file.
        path: PathBuf,
        /// File size in bytes.
        len: u64,
        /// Bytes per point.
        point_bytes: usize,
    },
    /// A point with a NaN or infinite coordinate, under the `Error` policy.
    #[error("{}: byte {offset}: point {index} has a non-finite coordinate", path.display())]
    NonFinite {
        /// The file.
        path: PathBuf,
        /// Point index.
        index: usize,
        /// Byte offset of the point.
        offset: u64,
    },
    /// A binary format (npy, pickle, png, bin) is malformed at a byte offset.
    #[error("{}: byte {offset}: {msg}", path.display())]
    Binary {
        /// The file.
        path: PathBuf,
        /// Byte offset where decoding failed.
        offset: u64,
        /// What is wrong.
        msg: String,
    },
    /// A file decoded but does not hold what was expected (pickle structure, npy dtype or shape, layout).
    #[error("{}: {msg}", path.display())]
    Structure {
        /// The file.
        path: PathBuf,
        /// What was expected and what was found.
        msg: String,
    },
    /// Calibration matrices that cannot be inverted.
    #[error("{}: R0_rect * Tr_velo_to_cam is not invertible", path.display())]
    SingularCalibration {
        /// The file.
        path: PathBuf,
    },
    /// A value that cannot be written (non-finite number, unsupported class name...).
    #[error("{}: cannot write: {msg}", path.display())]
    Unwritable {
        /// The file being written.
        path: PathBuf,
        /// Why.
        msg: String,
    },
    /// A file read once for a whole dataset (a CrashD folder's info pickle, when the dataset was opened) failed,
    /// and a frame needs it: the original error, shared by every frame of the folder.
    #[error("unreadable {what}: {source}")]
    Earlier {
        /// What the file is.
        what: &'static str,
        /// The error reading it gave.
        source: std::sync::Arc<IoError>,
    },
}

impl IoError {
    /// The file this error is about.
    #[must_use]
    pub fn path(&self) -> &Path {
        match self {
            Self::Os { path, .. }
            | Self::Missing { path, .. }
            | Self::Columns { path, .. }
            | Self::Number { path, .. }
            | Self::MissingKey { path, .. }
            | Self::Text { path, .. }
            | Self::BinSize { path, .. }
            | Self::NonFinite { path, .. }
            | Self::Binary { path, .. }
            | Self::Structure { path, .. }
            | Self::SingularCalibration { path }
            | Self::Unwritable { path, .. } => path,
            Self::Earlier { source, .. } => source.path(),
        }
    }

    /// An OS error on `path`, turned into [`IoError::Missing`] when the file does not exist.
    pub(crate) fn os(path: &Path, source: std::io::Error) -> Self {
        if source.kind() == std::io::ErrorKind::NotFound {
            Self::Missing { path: path.to_path_buf(), what: source.to_string() }
        } else {
            Self::Os { path: path.to_path_buf(), source }
        }
    }

    pub(crate) fn structure(path: &Path, msg: impl Into<String>) -> Self {
        Self::Structure { path: path.to_path_buf(), msg: msg.into() }
    }

    pub(crate) fn binary(path: &Path, offset: u64, msg: impl Into<String>) -> Self {
        Self::Binary { path: path.to_path_buf(), offset, msg: msg.into() }
    }
}

/// Reads a whole file, mapping the OS error to [`IoError`].
pub(crate) fn read_bytes(path: &Path) -> Result<Vec<u8>, IoError> {
    std::fs::read(path).map_err(|e| IoError::os(path, e))
}

/// Reads a whole UTF-8 text file. Invalid UTF-8 is a [`IoError::Binary`] at the first bad byte.
pub(crate) fn read_text(path: &Path) -> Result<String, IoError> {
    let bytes = read_bytes(path)?;
    String::from_utf8(bytes).map_err(|e| {
        let at = e.utf8_error().valid_up_to() as u64;
        IoError::binary(path, at, "not valid UTF-8 text")
    })
}
