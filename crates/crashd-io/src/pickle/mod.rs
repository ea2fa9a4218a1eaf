//! Pickles: a bounded decoder for the subset dataset tools write (protocols 2-5: plain Python values, numpy arrays
//! via `_reconstruct` + `__setstate__`, numpy scalars) and a protocol-2 writer. Split into the value type
//! (`value`), the opcode machine (`machine`), the bounded decoder (`decode`) and the encoder (`encode`).

mod decode;
mod encode;
mod machine;
mod value;

pub use decode::{PickleLimits, parse_pickle, parse_pickle_with, read_pickle};
pub use encode::{encode_pickle, write_pickle};
pub use value::{ArrayData, NdArray, Value};
