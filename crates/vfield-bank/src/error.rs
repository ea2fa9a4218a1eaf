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
    /// A path to write a bank or shard to that names no file (it ends in `..`, or is a root or empty).
    #[error("{path}: names no file to write")]
    NoFileName {
        /// The path given.
        path: PathBuf,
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
    #[error("{path}: tensor `{tensor}`: {problem}")]
    Tensor {
        /// The file.
        path: PathBuf,
        /// The tensor's name.
        tensor: String,
        /// What is wrong.
        problem: TensorProblem,
    },
    /// A vector is not finite or exceeds eps (a bank must be a projected PGD result).
    #[error("{path}: field (group {group}, variant {variant}), root {root}: {problem}")]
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
        problem: VectorProblem,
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
    #[error("{path}: {problem}")]
    Merge {
        /// The shard file.
        path: PathBuf,
        /// What does not fit.
        problem: MergeProblem,
    },
}

/// What is wrong with a tensor of a bank or shard (or with the fields a bank is built from).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TensorProblem {
    /// The file has no tensor of that name.
    #[error("missing")]
    Missing,
    /// The tensor is not float32.
    #[error("dtype {found:?}, expected F32")]
    Dtype {
        /// Its dtype.
        found: safetensors::Dtype,
    },
    /// The tensor's shape is not the one the metadata implies.
    #[error("shape {found:?}, the metadata implies {expected:?}")]
    Shape {
        /// Its shape.
        found: Vec<usize>,
        /// The metadata's.
        expected: Vec<usize>,
    },
    /// A shard's `fields` is not `[G, J, R, 3]` for its groups and variants.
    #[error("shape {found:?}, expected [{groups}, {variants}, R, 3]")]
    ShardShape {
        /// Its shape.
        found: Vec<usize>,
        /// G.
        groups: usize,
        /// J, the shard's variants.
        variants: usize,
    },
    /// The metadata says 0 variants.
    #[error("a bank needs at least one variant")]
    NoVariant,
    /// Not G x N fields.
    #[error("{fields} fields, the metadata says {groups} groups x {variants} variants")]
    FieldCount {
        /// Fields given.
        fields: usize,
        /// G.
        groups: usize,
        /// N.
        variants: usize,
    },
    /// A field without one vector per lattice root.
    #[error("field {field} has {vectors} vectors, the lattice {roots} roots")]
    VectorCount {
        /// The field's index (`group * N + variant`).
        field: usize,
        /// Its vectors.
        vectors: usize,
        /// The lattice's roots.
        roots: usize,
    },
}

/// What is wrong with one vector of a field (a bank must be a projected PGD result).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum VectorProblem {
    /// A component is NaN or infinite.
    #[error("vector {vector:?} is not finite")]
    NotFinite {
        /// The vector.
        vector: [f32; 3],
    },
    /// A component's magnitude exceeds eps.
    #[error("vector {vector:?} exceeds eps = {eps} m")]
    ExceedsEps {
        /// The vector.
        vector: [f32; 3],
        /// The bank's eps, metres.
        eps: f64,
    },
}

/// Why shards do not form one bank.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MergeProblem {
    /// No shard given.
    #[error("nothing to merge")]
    NoShards,
    /// A shard's metadata (stats aside) differs from the first's.
    #[error("its metadata differs from {}'s (another learning run?)", first.display())]
    MetadataDiffers {
        /// The first shard.
        first: PathBuf,
    },
    /// A shard whose variant list, field sets and stats disagree in length.
    #[error("{variants} variants but {fields} field sets and {stats} stats")]
    Counts {
        /// Variants listed.
        variants: usize,
        /// Field sets held.
        fields: usize,
        /// Stats held.
        stats: usize,
    },
    /// A variant past the bank, or with another number of groups.
    #[error("variant {variant} with {groups_held} groups does not fit a bank of {groups} x {variants}")]
    DoesNotFit {
        /// The variant.
        variant: usize,
        /// Its groups.
        groups_held: usize,
        /// G.
        groups: usize,
        /// N.
        variants: usize,
    },
    /// A variant held by two shards.
    #[error("variant {variant} is in two shards")]
    Twice {
        /// The variant.
        variant: usize,
    },
    /// A variant held by no shard.
    #[error("variant {variant} is in no shard (a shard is missing or failed)")]
    Missing {
        /// The variant.
        variant: usize,
    },
    /// Fewer than two banks to pool.
    #[error("{banks} banks: pooling takes two or more")]
    PoolOfOne {
        /// How many were given.
        banks: usize,
    },
    /// A bank to pool applies its fields otherwise than the first (or was learned on another number of frames).
    #[error("its `{key}` differs from {}'s", first.display())]
    PoolDiffers {
        /// The first metadata key that differs.
        key: &'static str,
        /// The first bank.
        first: PathBuf,
    },
    /// A bank to pool without a stats entry per variant.
    #[error(
        "{variants} variants but {stats} stats: a bank without per-variant stats (hand-made?) cannot say its detectors"
    )]
    NoStats {
        /// Its variants.
        variants: usize,
        /// Its stats.
        stats: usize,
    },
    /// A variant whose detector and seed are already in the pool (a bank given twice).
    #[error("variant {variant} (seed {seed}) is already pooled, from the same detector")]
    PooledTwice {
        /// Its index in its bank.
        variant: usize,
        /// Its seed.
        seed: u64,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The typed problems say what the free-text messages said.
    #[test]
    fn problems_keep_their_messages() {
        let t =
            |p: TensorProblem| BankError::Tensor { path: "b.safetensors".into(), tensor: "fields".into(), problem: p };
        assert_eq!(t(TensorProblem::Missing).to_string(), "b.safetensors: tensor `fields`: missing");
        assert_eq!(
            t(TensorProblem::Dtype { found: safetensors::Dtype::F64 }).to_string(),
            "b.safetensors: tensor `fields`: dtype F64, expected F32"
        );
        assert_eq!(
            t(TensorProblem::Shape { found: vec![2, 3], expected: vec![4, 3] }).to_string(),
            "b.safetensors: tensor `fields`: shape [2, 3], the metadata implies [4, 3]"
        );
        assert_eq!(
            t(TensorProblem::ShardShape { found: vec![1], groups: 12, variants: 2 }).to_string(),
            "b.safetensors: tensor `fields`: shape [1], expected [12, 2, R, 3]"
        );
        assert_eq!(
            t(TensorProblem::FieldCount { fields: 5, groups: 2, variants: 3 }).to_string(),
            "b.safetensors: tensor `fields`: 5 fields, the metadata says 2 groups x 3 variants"
        );
        assert_eq!(
            t(TensorProblem::VectorCount { field: 1, vectors: 7, roots: 8 }).to_string(),
            "b.safetensors: tensor `fields`: field 1 has 7 vectors, the lattice 8 roots"
        );
        let v = BankError::Vector {
            path: "b".into(),
            group: 0,
            variant: 1,
            root: 2,
            problem: VectorProblem::ExceedsEps { vector: [0.5, 0.0, 0.0], eps: 0.3 },
        };
        assert_eq!(v.to_string(), "b: field (group 0, variant 1), root 2: vector [0.5, 0.0, 0.0] exceeds eps = 0.3 m");
        let m = |p: MergeProblem| BankError::Merge { path: "s1".into(), problem: p }.to_string();
        assert_eq!(
            m(MergeProblem::MetadataDiffers { first: "s0".into() }),
            "s1: its metadata differs from s0's (another learning run?)"
        );
        assert_eq!(
            m(MergeProblem::Counts { variants: 2, fields: 1, stats: 2 }),
            "s1: 2 variants but 1 field sets and 2 stats"
        );
        assert_eq!(
            m(MergeProblem::DoesNotFit { variant: 4, groups_held: 12, groups: 12, variants: 3 }),
            "s1: variant 4 with 12 groups does not fit a bank of 12 x 3"
        );
        assert_eq!(
            m(MergeProblem::Missing { variant: 0 }),
            "s1: variant 0 is in no shard (a shard is missing or failed)"
        );
    }
}
