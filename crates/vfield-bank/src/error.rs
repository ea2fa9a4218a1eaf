//! [`BankError`]: what can be wrong with a bank or shard file, always naming the file (and the tensor or metadata
//! key) so that a reader of the message can open the spot.

use std::path::PathBuf;

/// Errors of reading, checking, writing and merging banks.
#[derive(Debug, thiserror::Error)]
pub enum BankError {
    /// The operating system refused a file operation.
    #[error("{path}: {source}")]
    Os {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Not a readable safetensors file (truncated, corrupt header, offsets that do not cover the data).
    #[error("{path}: not a valid safetensors file: {source}")]
    Format {
        /// The file.
        path: PathBuf,
        /// safetensors' own error.
        source: safetensors::SafeTensorError,
    },
    /// A metadata entry is missing or malformed.
    #[error("{path}: {source}")]
    Metadata {
        /// The file.
        path: PathBuf,
        /// The key and what is wrong with it (boxed: it is large and rare).
        source: Box<crate::MetaError>,
    },
    /// A tensor is missing or has another dtype or shape than the metadata implies.
    #[error("{path}: tensor `{tensor}`: {message}")]
    Tensor {
        /// The file.
        path: PathBuf,
        /// The tensor's name.
        tensor: String,
        /// What is wrong.
        message: String,
    },
    /// A vector is not finite or exceeds eps (a bank must be a projected PGD result).
    #[error("{path}: field (group {group}, variant {variant}), root {root}: {message}")]
    Vector {
        /// The file.
        path: PathBuf,
        /// Group.
        group: usize,
        /// Variant.
        variant: usize,
        /// Root index.
        root: usize,
        /// What is wrong.
        message: String,
    },
    /// The roots stored do not match the lattice the parameters define.
    #[error("{path}: root {root} is {stored:?}, the lattice of t and default_box puts it at {expected:?}")]
    Roots {
        /// The file.
        path: PathBuf,
        /// Root index.
        root: usize,
        /// Stored.
        stored: [f32; 3],
        /// Computed.
        expected: [f32; 3],
    },
    /// The parameters describe no usable lattice.
    #[error("{path}: {source}")]
    Field {
        /// The file (or `<new bank>`).
        path: PathBuf,
        /// The geometry's error.
        source: vfield_geom::FieldError,
    },
    /// Applying a field failed.
    #[error("deforming with field (group {group}, variant {variant}): {source}")]
    Deform {
        /// Group.
        group: usize,
        /// Variant.
        variant: usize,
        /// The cause.
        source: vfield_geom::DeformError,
    },
    /// A group or variant index past the bank.
    #[error("field (group {group}, variant {variant}) is not in a bank of {groups} x {variants}")]
    NoSuchField {
        /// Group asked for.
        group: usize,
        /// Variant asked for.
        variant: usize,
        /// G.
        groups: usize,
        /// N.
        variants: usize,
    },
    /// Shards that do not form one bank.
    #[error("{path}: {message}")]
    Merge {
        /// The shard file.
        path: PathBuf,
        /// What does not fit.
        message: String,
    },
}
