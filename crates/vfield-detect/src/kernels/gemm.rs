//! Batched f32 matrix products straight into our own buffers through the `gemm` crate burn-flex calls (same
//! version, features and bits, without burn-flex's zero-fill and copy); the one `unsafe` call of the library crates,
//! behind a wrapper that checks every index first (docs/METHOD.md, "vfield-detect's burn-flex kernels").
#![allow(unsafe_code)]

use rayon::prelude::*;

/// burn-flex's thresholds (burn-flex 0.22.1, `ops/matmul.rs`): a matrix product of this many multiply-adds or
/// more runs on all threads ...
const PARALLEL_THRESHOLD: usize = 192 * 192 * 192;
/// ... and a batch of at least 4 with this many in all runs its matrices in parallel, one per thread.
const BATCH_PARALLEL_THRESHOLD: usize = 128 * 128 * 128;

/// A batch of matrices in a slice: matrix `b`, row `i`, column `j` at `offset + b batch + i row + j col`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Matrices<'a> {
    pub(crate) data: &'a [f32],
    pub(crate) offset: usize,
    /// Strides in elements; a batch stride of 0 broadcasts one matrix to the whole batch.
    pub(crate) batch: usize,
    pub(crate) row: usize,
    pub(crate) col: usize,
}

impl<'a> Matrices<'a> {
    /// Row-major contiguous `[batch, rows, cols]` matrices.
    pub(crate) fn row_major(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self { data, offset: 0, batch: rows * cols, row: cols, col: 1 }
    }

    /// The same matrices transposed (a view: the strides swap).
    pub(crate) fn t(self) -> Self {
        Self { row: self.col, col: self.row, ..self }
    }

    /// Whether every element of `batch` matrices of `rows x cols` lies in the slice.
    fn fits(&self, batch: usize, rows: usize, cols: usize) -> bool {
        if batch == 0 || rows == 0 || cols == 0 {
            return true;
        }
        let last = (batch - 1)
            .checked_mul(self.batch)
            .and_then(|b| (rows - 1).checked_mul(self.row).and_then(|r| b.checked_add(r)))
            .and_then(|br| (cols - 1).checked_mul(self.col).and_then(|c| br.checked_add(c)))
            .and_then(|brc| brc.checked_add(self.offset));
        last.is_some_and(|last| last < self.data.len())
            && [self.batch, self.row, self.col].iter().all(|&s| isize::try_from(s).is_ok())
    }
}

/// The sizes of a batched product did not fit its operands.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("batched matrix product {batch} x [{m} x {k}] [{k} x {n}]: an operand is out of bounds")]
pub(crate) struct OutOfBounds {
    batch: usize,
    m: usize,
    k: usize,
    n: usize,
}

/// `out[b] = lhs[b] rhs[b]`, `b < batch`, with `lhs` `m x k` and `rhs` `k x n`: a new row-major
/// `[batch, m, n]` vector.
pub(crate) fn batched_matmul(
    batch: usize,
    m: usize,
    k: usize,
    n: usize,
    lhs: Matrices<'_>,
    rhs: Matrices<'_>,
) -> Result<Vec<f32>, OutOfBounds> {
    let size = m.checked_mul(n).and_then(|mn| mn.checked_mul(batch));
    let (Some(len), true, true) = (size, lhs.fits(batch, m, k), rhs.fits(batch, k, n)) else {
        return Err(OutOfBounds { batch, m, k, n });
    };
    if len == 0 || k == 0 {
        return Ok(vec![0.0; len]);
    }
    let mut out: Vec<f32> = Vec::with_capacity(len);
    let one = |dst: &mut [std::mem::MaybeUninit<f32>], b: usize, parallelism: gemm::Parallelism| {
        let (l, r) = (lhs.offset + b * lhs.batch, rhs.offset + b * rhs.batch);
        // SAFETY: `dst` is `m n` elements, written as row-major `m x n` (row stride `n`, column stride 1) and not
        // read (`read_dst` false). `fits` checked above that every element `l + i row + p col` (`i < m`, `p < k`)
        // of `lhs` and `r + p row + j col` (`p < k`, `j < n`) of `rhs` lies in its slice, and that the strides
        // fit `isize`; the shared borrows keep the operands alive and unchanged during the call, and they cannot
        // alias `dst`, which is borrowed mutably.
        unsafe {
            gemm::gemm(
                m,
                n,
                k,
                dst.as_mut_ptr().cast::<f32>(),
                1,
                n as isize,
                false,
                lhs.data.as_ptr().add(l),
                lhs.col as isize,
                lhs.row as isize,
                rhs.data.as_ptr().add(r),
                rhs.col as isize,
                rhs.row as isize,
                0.0f32,
                1.0f32,
                false,
                false,
                false,
                parallelism,
            );
        }
    };
    let spare = &mut out.spare_capacity_mut()[..len];
    let per_matrix = m * n * k;
    let total = batch.saturating_mul(per_matrix);
    let in_parallel = batch >= 4 && total >= BATCH_PARALLEL_THRESHOLD;
    if per_matrix >= PARALLEL_THRESHOLD && !in_parallel {
        for (b, dst) in spare.chunks_mut(m * n).enumerate() {
            one(dst, b, gemm::Parallelism::Rayon(0));
        }
    } else if total >= BATCH_PARALLEL_THRESHOLD && batch > 1 {
        spare.par_chunks_mut(m * n).enumerate().for_each(|(b, dst)| one(dst, b, gemm::Parallelism::None));
    } else {
        for (b, dst) in spare.chunks_mut(m * n).enumerate() {
            one(dst, b, gemm::Parallelism::None);
        }
    }
    // SAFETY: the loops above gave every one of the first `len` elements to exactly one `gemm` call, which wrote
    // it (k >= 1).
    unsafe { out.set_len(len) };
    Ok(out)
}

/// [`batched_matmul`] for operands sized by the caller from the same shapes as its outputs (the convolutions'
/// column and tile matrices), where an out-of-bounds operand is a bug in the caller, not a bad input.
pub(crate) fn product(batch: usize, m: usize, k: usize, n: usize, lhs: Matrices<'_>, rhs: Matrices<'_>) -> Vec<f32> {
    batched_matmul(batch, m, k, n, lhs, rhs)
        .unwrap_or_else(|e| unreachable!("{e}: the caller allocates its operands with these sizes"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::backend::Flex;
    use burn::backend::ops::FloatTensorOps;
    use burn::tensor::Shape;

    use crate::kernels::tensor::{f32_tensor, with_values};

    fn random(n: usize, seed: u64) -> Vec<f32> {
        let mut rng = vfield_geom::rng::SplitMix64::new(seed);
        (0..n).map(|_| rng.uniform(-1.0, 1.0) as f32).collect()
    }

    /// Bit for bit what burn-flex's `float_matmul` gives, for each of its strategies (one small product, a
    /// batch run in parallel, a large product on all threads) and with transposed and broadcast operands.
    #[test]
    fn equals_burn_flex_bit_for_bit() {
        for (batch, m, k, n) in [(1, 3, 5, 4), (16, 24, 16, 300), (2, 200, 190, 210), (16, 7, 9, 5)] {
            let a = random(batch * m * k, 1);
            let b = random(batch * k * n, 2);
            let got = batched_matmul(batch, m, k, n, Matrices::row_major(&a, m, k), Matrices::row_major(&b, k, n));
            let want = Flex::float_matmul(f32_tensor(a.clone(), [batch, m, k]), f32_tensor(b.clone(), [batch, k, n]));
            assert_eq!(got, Ok(with_values(&want, <[f32]>::to_vec)), "{batch} x {m} x {k} x {n}");

            // `a^T b'` with `a` stored as `[batch, k, m]`, and `w b` with one `w` for the whole batch.
            let at = random(batch * k * m, 3);
            let got = batched_matmul(batch, m, k, n, Matrices::row_major(&at, k, m).t(), Matrices::row_major(&b, k, n));
            let at_t = Flex::float_swap_dims(f32_tensor(at.clone(), [batch, k, m]), 1, 2);
            let want = Flex::float_matmul(at_t, f32_tensor(b.clone(), [batch, k, n]));
            assert_eq!(got, Ok(with_values(&want, <[f32]>::to_vec)), "transposed {batch} x {m} x {k} x {n}");

            let w = random(m * k, 4);
            let lhs = Matrices { batch: 0, ..Matrices::row_major(&w, m, k) };
            let got = batched_matmul(batch, m, k, n, lhs, Matrices::row_major(&b, k, n));
            let w_b = Flex::float_reshape(f32_tensor(w.clone(), [m, k]), Shape::new([1, m, k]));
            let want = Flex::float_matmul(w_b, f32_tensor(b, [batch, k, n]));
            assert_eq!(got, Ok(with_values(&want, <[f32]>::to_vec)), "broadcast {batch} x {m} x {k} x {n}");
        }
    }

    #[test]
    fn operands_out_of_bounds_are_refused() {
        let a = vec![1.0f32; 6];
        let b = vec![1.0f32; 5];
        let err = batched_matmul(1, 2, 3, 2, Matrices::row_major(&a, 2, 3), Matrices::row_major(&b, 3, 2));
        assert_eq!(err, Err(OutOfBounds { batch: 1, m: 2, k: 3, n: 2 }));
        let off = Matrices { offset: 1, ..Matrices::row_major(&a, 2, 3) };
        assert!(batched_matmul(1, 2, 3, 1, off, Matrices::row_major(&b, 3, 1)).is_err());
        assert_eq!(
            batched_matmul(1, 2, 0, 2, Matrices::row_major(&a, 2, 0), Matrices::row_major(&b, 0, 2)),
            Ok(vec![0.0; 4])
        );
    }
}
