//! The 3D-VField vector field (paper Sec. 3.1-3.2): a lattice of roots over the default box `B_o`, one 3-vector
//! per root, and the ray-constrained deformation of one object's points, exposed as a reusable [`DeformPlan`].
//! Details: docs/METHOD.md, "vfield-geom's algorithms", `field`.

mod knn;
mod lattice;
mod params;
mod plan;
mod two;

pub use knn::FieldIndex;
pub use lattice::{Lattice, VectorField};
pub use params::{Aggregation, FieldError, FieldParams, Slide, Variant};
pub use plan::DeformPlan;

use lattice::root_coordinate;
use plan::{BoxFrame, push_weights};
