//! The pseudo-image (OpenPCDet `PointPillarScatter`): pillar features written into a zero BEV canvas by an indexed
//! add, which has exact gradients (every pillar owns a distinct cell, so add equals assign).

use burn::prelude::*;
use burn::tensor::IndexingUpdateOp;

/// `[P, C]` pillar features and their flat cells `b * ny * nx + iy * nx + ix` -> `[B, C, ny, nx]`.
#[must_use]
pub fn scatter(features: Tensor<2>, cells: Tensor<1, Int>, batch: usize, nx: usize, ny: usize) -> Tensor<4> {
    let [_, c] = features.dims();
    let device = features.device();
    let canvas = Tensor::<2>::zeros([batch * ny * nx, c], &device);
    let canvas = canvas.select_assign(0, cells, features, IndexingUpdateOp::Add);
    canvas.reshape([batch, ny, nx, c]).permute([0, 3, 1, 2])
}
