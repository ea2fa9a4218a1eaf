//! # vfield-core
//!
//! 3D-VField itself (Lehner et al., CVPR 2022): learning the `G x N` vector fields of a
//! [`vfield_bank::FieldBank`] adversarially against a frozen detector, and attacking a split with a bank.
//!
//! | module | owns |
//! |---|---|
//! | [`config`] | the TOML configuration of `vfield learn` (field, grouping, schedule; the paper's defaults) |
//! | [`scenes`] | the deformable objects of each frame with their groups and plans; displacements and field gradients |
//! | [`loss`] | the adversarial loss `L_adv` (Sec. 3.1), in its stable softplus form |
//! | [`adam`] | Adam on the host with the L-inf projection (the PGD step) |
//! | [`learn`] | the learner: variants, epochs, checkpoints and resumption, shards |
//! | [`attack`] | deforming a split with fields or a bank, and the ASR |
//! | [`baselines`] | the sample-specific attacks of Table 1 (iterative gradient L2, Chamfer, generation, removal) |
//! | [`adversarial`] | their examples cached per training frame, and the pipeline step that swaps them in |
pub mod adam;
pub mod adversarial;
pub mod attack;
pub mod baselines;
pub mod config;
pub mod learn;
pub mod loss;
pub mod scenes;

pub use config::Config;
pub use learn::{EpochRecord, LearnError, LearnObserver, LearnOptions, LearnOutput, Quiet, learn};
