//! The pseudo-image (OpenPCDet `PointPillarScatter`): pillar features written into a zero BEV canvas by an indexed
//! add, which has exact gradients (every pillar owns a distinct cell, so add equals assign).

use burn::prelude::*;
use burn::tensor::IndexingUpdateOp;

/// `[P, C]` pillar features and their flat cells `b * ny * nx + iy * nx + ix` -> `[B, C, ny, nx]`.
///
/// Each feature goes straight to its place in the row-major `[B, C, ny, nx]` canvas (one flat scatter, each
/// index `b C ny nx + c ny nx + iy nx + ix` computed from its cell), so the canvas needs no copy from channels-last
/// before the first convolution, and the features' gradient is a gather from the canvas's.
#[must_use]
pub fn scatter(features: Tensor<2>, cells: Tensor<1, Int>, batch: usize, nx: usize, ny: usize) -> Tensor<4> {
    let [p, c] = features.dims();
    let device = features.device();
    let plane = i64::try_from(ny * nx).unwrap_or(i64::MAX);
    let channels = i64::try_from(c).unwrap_or(i64::MAX);
    let cells = cells.reshape([p, 1]);
    let base = cells.clone().div_scalar(plane).mul_scalar(channels * plane) + cells.remainder_scalar(plane);
    let offsets = Tensor::<1, Int>::arange(0..channels, &device).mul_scalar(plane).reshape([1, c]);
    let index = (base + offsets).reshape([p * c]);
    let canvas = Tensor::<1>::zeros([batch * c * ny * nx], &device);
    canvas.scatter(0, index, features.reshape([p * c]), IndexingUpdateOp::Add).reshape([batch, c, ny, nx])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The canvas of the channels-last scatter it replaces, value for value, and the features' gradient is the
    /// canvas gradient at each pillar's cell.
    #[test]
    fn scatter_places_each_feature_in_its_cell_and_channel() {
        let device = Device::flex().autodiff();
        device.seed(3);
        let (batch, nx, ny, c) = (2, 5, 3, 4);
        let cells_v = [0i64, 7, 14, 15, 22, 29];
        let p = cells_v.len();
        let features =
            Tensor::<2>::random([p, c], burn::tensor::Distribution::Normal(0.0, 1.0), &device).require_grad();
        let cells = Tensor::<1, Int>::from_data(TensorData::new(cells_v.to_vec(), [p]), &device);
        let canvas = scatter(features.clone(), cells.clone(), batch, nx, ny);
        assert_eq!(canvas.dims(), [batch, c, ny, nx]);
        let reference = Tensor::<2>::zeros([batch * ny * nx, c], &device)
            .select_assign(0, cells, features.clone(), IndexingUpdateOp::Add)
            .reshape([batch, ny, nx, c])
            .permute([0, 3, 1, 2]);
        let (a, b): (Vec<f32>, Vec<f32>) =
            (canvas.clone().into_data().try_into_vec().unwrap(), reference.into_data().try_into_vec().unwrap());
        assert_eq!(a, b);
        let weights =
            Tensor::<1, Int>::arange(0..(batch * c * ny * nx) as i64, &device).float().reshape([batch, c, ny, nx]);
        let g = (canvas * weights).sum().backward();
        let grad: Vec<f32> = features.grad(&g).unwrap().into_data().try_into_vec().unwrap();
        for (i, &cell) in cells_v.iter().enumerate() {
            let (b, rest) = (cell as usize / (nx * ny), cell as usize % (nx * ny));
            for ch in 0..c {
                assert_eq!(grad[i * c + ch], ((b * c + ch) * nx * ny + rest) as f32, "pillar {i} channel {ch}");
            }
        }
    }
}
