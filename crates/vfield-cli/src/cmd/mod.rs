//! One module per subcommand.
pub mod attack;
pub mod augment;
pub mod bank;
pub mod bench;
pub mod convert;
pub mod demo;
pub mod eval;
pub mod inspect;
pub mod learn;
pub mod predict;
pub mod render;
pub mod sim;
pub mod stats;
pub mod train;
