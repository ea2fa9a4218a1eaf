//! # vfield-geom
//!
//! Geometry for 3D-VField (CVPR 2022), with no IO, no file format and no neural-network dependency: the crate a
//! data loader imports alone to deform LiDAR objects the way the paper does, by sliding each point of an object
//! along its view ray by a vector field learned adversarially against a detector.
//!
//! Frame: LiDAR (KITTI velodyne): x forward, y left, z up, metres, radians, sensor at the origin unless stated.
//!
//! | module | owns |
//! |---|---|
//! | [`box3`] | [`Box3`] (LiDAR frame), its local frame, corners and containment |
//! | [`iou`] | exact rotated BEV / 3D IoU and pairwise matrices |
//! | [`inbox`] | points in boxes for a whole frame |
//! | [`field`] | lattice, [`field::VectorField`], [`field::FieldParams`], the deformation and its reusable plan |
//! | [`rotation`] | relative rotation and the G bins (also distance / point-count groupings) |
//! | [`deformation`] | the [`Deformation`] seam (never adds or removes a point): fields, SN resizing |
//! | [`noise`] | test-time point noise (removes or adds points; not a deformation) |
//! | [`ground`] | the ground plane of a scene fitted to its points |
//! | [`chamfer`] | Chamfer distances |
//! | [`rng`] | the seeded generator behind every random choice |
//!
//! ```
//! use nalgebra::Point3;
//! use vfield_geom::Box3;
//! use vfield_geom::field::{FieldIndex, FieldParams, VectorField};
//!
//! // The paper's defaults: t = 0.2 m over a 4.6 x 1.8 x 1.6 m box (1656 roots), eps = 0.3 m, k = 2, ray on.
//! let params = FieldParams::default();
//! let index = FieldIndex::new(&params)?;
//! let mut field = VectorField::random_uniform(index.lattice(), 0.3, 42);
//! field.project_linf(params.eps);
//!
//! // A toy car 12 m ahead, 30 degrees off the x axis, and a few points on and off it.
//! let car = Box3::new([12.0, 2.0, -0.9], [3.9, 1.6, 1.5], 0.5);
//! let mut points: Vec<[f32; 4]> = (0..50)
//!     .map(|i| {
//!         let s = i as f64 / 49.0 - 0.5;
//!         let p = car.velo_from_local(&Point3::new(3.8 * s, -0.7, 0.6 * s));
//!         [p.x as f32, p.y as f32, p.z as f32, 0.5]
//!     })
//!     .chain([[40.0, 0.0, 0.0, 1.0]])
//!     .collect();
//! let before = points.clone();
//!
//! let plan = index.deform(&field, &mut points, &car, &Point3::origin(), &params)?;
//! let largest = before
//!     .iter()
//!     .zip(&points)
//!     .map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt())
//!     .fold(0.0f32, f32::max);
//! println!("moved {} points, largest displacement {:.1} cm", plan.len(), 100.0 * largest);
//! assert_eq!(points.len(), before.len()); // no point added or removed
//! assert_eq!(points[50], before[50]); // the point off the car is untouched
//! assert!(largest <= 0.3 + 1e-6);
//! # Ok::<(), vfield_geom::field::FieldError>(())
//! ```
pub mod box3;
pub mod chamfer;
pub mod deformation;
pub mod field;
pub mod ground;
pub mod inbox;
pub mod iou;
pub mod noise;
pub mod point;
pub mod rng;
pub mod rotation;
#[cfg(test)]
mod test_support;

pub use box3::{Box3, wrap_angle};
pub use chamfer::{ChamferTo, chamfer_one_way, chamfer_symmetric};
pub use deformation::{DeformContext, DeformError, DeformReport, Deformation, FieldDeformation, SnResize};
pub use field::{Aggregation, DeformPlan, FieldError, FieldIndex, FieldParams, Lattice, Slide, Variant, VectorField};
pub use ground::{GroundPlane, ground_plane};
pub use inbox::{box_index_per_point, count_points_in_boxes, points_in_boxes};
pub use iou::{bev_overlap_area, iou_3d, iou_3d_matrix, iou_bev, iou_bev_matrix};
pub use noise::{NoiseReport, PointNoise};
pub use point::PointXyz;
pub use rotation::{Bins, GroupBy, relative_rotation};
