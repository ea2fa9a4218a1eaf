//! Running the detector: the [`train::Trainer`] (epochs, validation, checkpoints, resumption), batched inference
//! and AP through vfield-eval (`evaluate`), KITTI-format prediction files (`predict`), and backends by name.

pub mod device;
pub mod evaluate;
pub mod predict;
pub mod train;
