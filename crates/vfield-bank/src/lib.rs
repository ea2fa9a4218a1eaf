//! # vfield-bank
//!
//! The artifact 3D-VField users keep: a bank of `G x N` vector fields (G bins of relative rotation, or distance,
//! or point count; N variants each) learned against a detector, in safetensors so that PyTorch and numpy load it
//! with one call, and the code that applies its fields to objects. No deep-learning stack: a data loader, the
//! `vfield augment` command and the Python package use it as it is.
//!
//! | module | owns |
//! |---|---|
//! | [`meta`] | [`BankMeta`]: how the fields were made and are applied (the file's metadata) |
//! | [`format`] | the safetensors layout, the deterministic writer and the checked reader |
//! | [`bank`] | [`FieldBank`]: fields by `(group, variant)`, the group of an object, deforming objects and scenes |
//! | [`shard`] | [`Shard`]: a share of the fields learned by one job, and [`merge`]: shards into a bank |
//! | [`pool`](mod@pool) | [`pool()`]: the variants of banks learned against several detectors, as one bank |
//! | [`error`] | [`BankError`], naming the file and what is wrong |
//!
//! ```
//! use vfield_bank::{BankMeta, FieldBank};
//! use vfield_geom::{Box3, FieldParams, VectorField, field::Lattice};
//!
//! // A bank of random fields (2 groups x 1 variant), written and read back.
//! let meta = BankMeta::new(FieldParams::default(), vfield_geom::Bins::relative_rotation(2), 1, "Car");
//! let lattice = Lattice::new(&meta.params)?;
//! let fields = (0..2).map(|g| VectorField::random_uniform(&lattice, 0.3, g)).collect();
//! let bank = FieldBank::new(meta, fields)?;
//! let dir = tempfile::tempdir()?;
//! let path = dir.path().join("bank.safetensors");
//! bank.save(&path)?;
//! let back = FieldBank::load(&path)?;
//! assert_eq!(back.to_bytes(), bank.to_bytes());
//!
//! // Deform one car with the field of its group, variant 0.
//! let car = Box3::new([12.0, 2.0, -0.9], [3.9, 1.6, 1.5], 0.5);
//! let mut points = vec![[10.1f32, 1.6, -0.8, 0.3]];
//! let g = back.group_of(&car, &nalgebra::Point3::origin(), 1);
//! back.deform_object(&mut points, &car, g, 0, &nalgebra::Point3::origin(), None)?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
pub mod bank;
pub mod error;
pub mod format;
pub mod meta;
pub mod pool;
pub mod shard;

pub use bank::{Applied, FieldBank, ObjectPolicy, ScenePolicy};
pub use error::{BankError, MergeProblem, TensorProblem, VectorProblem};
pub use meta::{BankMeta, DetectorInfo, FORMAT_VERSION, MetaError, MetaProblem, POOLED, VariantStats};
pub use pool::pool;
pub use shard::{BadShard, Shard, ShardSpec, merge};
