//! The stride-1 3x3 convolutions (padding 1) as Winograd F(2x2, 3x3) (Lavin & Gray 2016): tile transforms and 16
//! channel-reduction matrix products per pass, each backward transform the exact adjoint of a forward one
//! (docs/METHOD.md, "vfield-detect's burn-flex kernels").

use burn::backend::flex::FlexTensor;
use rayon::prelude::*;

use crate::kernels::gemm::{Matrices, product};
use crate::kernels::tensor::{f32_tensor, with_values};

/// `B^T` of F(2x2, 3x3): row `r` gives transformed row `r` of a 4x4 input patch.
const BT: [[f32; 4]; 4] = [[1.0, 0.0, -1.0, 0.0], [0.0, 1.0, 1.0, 0.0], [0.0, -1.0, 1.0, 0.0], [0.0, 1.0, 0.0, -1.0]];
/// `A` of F(2x2, 3x3) (`[4, 2]`): the output tile is `A^T M A`.
const A: [[f32; 2]; 4] = [[1.0, 0.0], [1.0, 1.0], [1.0, -1.0], [0.0, -1.0]];
/// `G` of F(2x2, 3x3) (`[4, 3]`): the transformed kernel is `G g G^T`.
const G: [[f32; 3]; 4] = [[1.0, 0.0, 0.0], [0.5, 0.5, 0.5], [0.5, -0.5, 0.5], [0.0, 0.0, 1.0]];

/// The tiling of `b` frames of `c` planes of `h x w` values into 2x2 tiles.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Tiles {
    b: usize,
    c: usize,
    h: usize,
    w: usize,
    th: usize,
    tw: usize,
}

impl Tiles {
    fn new(b: usize, c: usize, h: usize, w: usize) -> Self {
        Self { b, c, h, w, th: h.div_ceil(2), tw: w.div_ceil(2) }
    }

    /// The columns of the transformed matrices: all tiles of all frames.
    fn count(&self) -> usize {
        self.b * self.th * self.tw
    }
}

/// The sizes of one convolution: `b` frames, `cin -> cout` channels, `h x w` in and out.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Sizes {
    pub(crate) b: usize,
    pub(crate) cin: usize,
    pub(crate) cout: usize,
    pub(crate) h: usize,
    pub(crate) w: usize,
}

impl Sizes {
    fn input(&self) -> Tiles {
        Tiles::new(self.b, self.cin, self.h, self.w)
    }

    fn output(&self) -> Tiles {
        Tiles::new(self.b, self.cout, self.h, self.w)
    }
}

/// The nonzero entries of each row of `k` (`by_row`) or of each column (`!by_row`), as (index, value).
fn nonzeros<const N: usize>(k: &[[f32; N]; 4], by_row: bool) -> Vec<Vec<(usize, f32)>> {
    let (outer, inner) = if by_row { (4, N) } else { (N, 4) };
    (0..outer)
        .map(|o| {
            (0..inner)
                .filter_map(|i| {
                    let v = if by_row { k[o][i] } else { k[i][o] };
                    (v != 0.0).then_some((i, v))
                })
                .collect()
        })
        .collect()
}

/// `dst += coef src`, element by element.
fn axpy(dst: &mut [f32], coef: f32, src: &[f32]) {
    for (d, v) in dst.iter_mut().zip(src) {
        *d += coef * v;
    }
}

/// The even and odd entries of `line`.
fn deinterleave(line: &[f32], even: &mut [f32], odd: &mut [f32]) {
    for ((pair, e), o) in line.chunks_exact(2).zip(even.iter_mut()).zip(odd.iter_mut()) {
        *e = pair[0];
        *o = pair[1];
    }
}

/// The tile transform `out[r 4 + s][t] = sum_{i, j < N} k[r][i] k[s][j] x[2 ti + i - off][2 tj + j - off]` of
/// every plane of `x` (`[B, C, H, W]`, zero outside), as `[16, C, T]` with tile `t = (b th + ti) tw + tj`.
fn gather<const N: usize>(x: &[f32], t: Tiles, k: &[[f32; N]; 4], off: usize) -> Vec<f32> {
    let tt = t.count();
    let mut out = vec![0.0f32; 16 * t.c * tt];
    // One task per channel, owning its 16 rows (one per transformed position) of the output.
    let mut rows: Vec<Vec<&mut [f32]>> = (0..t.c).map(|_| Vec::with_capacity(16)).collect();
    for block in out.chunks_mut(t.c * tt) {
        for (row, owner) in block.chunks_mut(tt).zip(rows.iter_mut()) {
            owner.push(row);
        }
    }
    let nz = nonzeros(k, true);
    // Line position `p` holds column `p - off`; the tiles read positions `2 tj + j < 2 tw + N`.
    let len = 2 * t.tw + N;
    rows.into_par_iter().enumerate().for_each(|(c, mut rows)| {
        let mut line = vec![0.0f32; len];
        let (mut even, mut odd) = (vec![0.0f32; len / 2], vec![0.0f32; len / 2]);
        for b in 0..t.b {
            let plane = &x[(b * t.c + c) * t.h * t.w..][..t.h * t.w];
            for ti in 0..t.th {
                let base = (b * t.th + ti) * t.tw;
                for (r, row_terms) in nz.iter().enumerate() {
                    line.fill(0.0);
                    for &(i, coef) in row_terms {
                        if let Some(y) = (2 * ti + i).checked_sub(off).filter(|&y| y < t.h) {
                            axpy(&mut line[off..off + t.w], coef, &plane[y * t.w..][..t.w]);
                        }
                    }
                    deinterleave(&line, &mut even, &mut odd);
                    for (s, col_terms) in nz.iter().enumerate() {
                        let dst = &mut rows[r * 4 + s][base..base + t.tw];
                        dst.fill(0.0);
                        for &(j, coef) in col_terms {
                            let src = if j % 2 == 0 { &even } else { &odd };
                            axpy(dst, coef, &src[j / 2..j / 2 + t.tw]);
                        }
                    }
                }
            }
        }
    });
    out
}

/// The adjoint of [`gather`]: `x[2 ti + i - off][2 tj + j - off] += sum_{r, s} k[r][i] k[s][j] m[r 4 + s][t]`
/// for `m` `[16, C, T]`, dropping the positions outside the planes; `x` `[B, C, H, W]`.
fn scatter<const N: usize>(m: &[f32], t: Tiles, k: &[[f32; N]; 4], off: usize) -> Vec<f32> {
    let tt = t.count();
    let mut x = vec![0.0f32; t.b * t.c * t.h * t.w];
    let nz = nonzeros(k, false);
    let len = 2 * t.tw + N;
    x.par_chunks_mut(t.h * t.w).enumerate().for_each(|(bc, plane)| {
        let (b, c) = (bc / t.c, bc % t.c);
        let mut sums = vec![vec![0.0f32; t.tw]; 4];
        let mut line = vec![0.0f32; len];
        let (mut even, mut odd) = (vec![0.0f32; len / 2], vec![0.0f32; len / 2]);
        for ti in 0..t.th {
            let base = (b * t.th + ti) * t.tw;
            for (i, row_terms) in nz.iter().enumerate() {
                let Some(y) = (2 * ti + i).checked_sub(off).filter(|&y| y < t.h) else { continue };
                // sums[s][tj] = sum_r k[r][i] m[r 4 + s][t]
                for (s, sum) in sums.iter_mut().enumerate() {
                    sum.fill(0.0);
                    for &(r, coef) in row_terms {
                        axpy(sum, coef, &m[((r * 4 + s) * t.c + c) * tt + base..][..t.tw]);
                    }
                }
                // line[2 tj + j] = sum_s k[s][j] sums[s][tj]
                even.fill(0.0);
                odd.fill(0.0);
                for (j, col_terms) in nz.iter().enumerate() {
                    let dst = if j % 2 == 0 { &mut even } else { &mut odd };
                    for &(s, coef) in col_terms {
                        axpy(&mut dst[j / 2..j / 2 + t.tw], coef, &sums[s]);
                    }
                }
                for ((pair, e), o) in line.chunks_exact_mut(2).zip(&even).zip(&odd) {
                    pair[0] = *e;
                    pair[1] = *o;
                }
                for (d, v) in plane[y * t.w..][..t.w].iter_mut().zip(&line[off..off + t.w]) {
                    *d += v;
                }
            }
        }
    });
    x
}

/// `U[r 4 + s][o][i] = (G w[o][i] G^T)[r][s]` for `w` `[C_out, C_in, 3, 3]`: `[16, C_out, C_in]`.
fn kernel_transform(w: &[f32], pairs: usize) -> Vec<f32> {
    let mut u = vec![0.0f32; 16 * pairs];
    u.par_chunks_mut(pairs).enumerate().for_each(|(rs, row)| {
        let (r, s) = (rs / 4, rs % 4);
        for (q, v) in row.iter_mut().enumerate() {
            let g = &w[q * 9..q * 9 + 9];
            let mut acc = 0.0f32;
            for i in 0..3 {
                for j in 0..3 {
                    acc += G[r][i] * G[s][j] * g[i * 3 + j];
                }
            }
            *v = acc;
        }
    });
    u
}

/// The adjoint of [`kernel_transform`]: `dw[o][i] = G^T dU[.][o][i] G`, `[C_out, C_in, 3, 3]`.
fn kernel_transform_adjoint(du: &[f32], pairs: usize) -> Vec<f32> {
    let mut dw = vec![0.0f32; 9 * pairs];
    dw.par_chunks_mut(9).enumerate().for_each(|(q, g)| {
        for (ij, v) in g.iter_mut().enumerate() {
            let (i, j) = (ij / 3, ij % 3);
            let mut acc = 0.0f32;
            for r in 0..4 {
                for s in 0..4 {
                    acc += G[r][i] * G[s][j] * du[(r * 4 + s) * pairs + q];
                }
            }
            *v = acc;
        }
    });
    dw
}

/// The transformed input `V` `[16, C_in, T]`.
fn input_tiles(x: &FlexTensor, z: Sizes) -> Vec<f32> {
    with_values(x, |x| gather(x, z.input(), &BT, 1))
}

/// The transformed kernel `U` `[16, C_out, C_in]`.
fn kernel_tiles(weight: &FlexTensor, z: Sizes) -> Vec<f32> {
    with_values(weight, |w| kernel_transform(w, z.cout * z.cin))
}

/// The convolution of `x` `[B, C_in, H, W]` with `weight` `[C_out, C_in, 3, 3]`, stride 1, padding 1.
pub(crate) fn forward(x: &FlexTensor, weight: &FlexTensor, z: Sizes) -> FlexTensor {
    let (u, v, tt) = (kernel_tiles(weight, z), input_tiles(x, z), z.input().count());
    let m = product(16, z.cout, z.cin, tt, Matrices::row_major(&u, z.cout, z.cin), Matrices::row_major(&v, z.cin, tt));
    f32_tensor(scatter(&m, z.output(), &A, 0), [z.b, z.cout, z.h, z.w])
}

/// The output gradient `dy` `[B, C_out, H, W]` in the transformed domain, `dM` `[16, C_out, T]`: shared by
/// both gradients.
pub(crate) fn output_grad_tiles(dy: &FlexTensor, z: Sizes) -> Vec<f32> {
    with_values(dy, |d| gather(d, z.output(), &A, 0))
}

/// The weight gradient `[C_out, C_in, 3, 3]` from the input and `dM`.
pub(crate) fn weight_grad(x: &FlexTensor, dm: &[f32], z: Sizes) -> FlexTensor {
    let (v, tt) = (input_tiles(x, z), z.input().count());
    let du =
        product(16, z.cout, tt, z.cin, Matrices::row_major(dm, z.cout, tt), Matrices::row_major(&v, z.cin, tt).t());
    f32_tensor(kernel_transform_adjoint(&du, z.cout * z.cin), [z.cout, z.cin, 3, 3])
}

/// The input gradient `[B, C_in, H, W]` from the weight and `dM`.
pub(crate) fn input_grad(weight: &FlexTensor, dm: &[f32], z: Sizes) -> FlexTensor {
    let (u, tt) = (kernel_tiles(weight, z), z.input().count());
    let dv =
        product(16, z.cin, z.cout, tt, Matrices::row_major(&u, z.cout, z.cin).t(), Matrices::row_major(dm, z.cout, tt));
    f32_tensor(scatter(&dv, z.input(), &BT, 1), [z.b, z.cin, z.h, z.w])
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn random(n: usize, seed: u64) -> Vec<f32> {
        let mut rng = vfield_geom::rng::SplitMix64::new(seed);
        (0..n).map(|_| rng.uniform(-1.0, 1.0) as f32).collect()
    }

    fn dot(a: &[f32], b: &[f32]) -> f64 {
        assert_eq!(a.len(), b.len());
        a.iter().zip(b).map(|(x, y)| f64::from(*x) * f64::from(*y)).sum()
    }

    /// The direct 3x3 correlation with zero padding 1, in f64: `[B, C_out, H, W]`.
    fn direct(x: &[f32], w: &[f32], z: Sizes) -> Vec<f64> {
        let mut y = vec![0.0f64; z.b * z.cout * z.h * z.w];
        for b in 0..z.b {
            for o in 0..z.cout {
                for oy in 0..z.h {
                    for ox in 0..z.w {
                        let mut acc = 0.0f64;
                        for i in 0..z.cin {
                            for kh in 0..3 {
                                for kw in 0..3 {
                                    let (iy, ix) = ((oy + kh).wrapping_sub(1), (ox + kw).wrapping_sub(1));
                                    if iy < z.h && ix < z.w {
                                        acc += f64::from(x[((b * z.cin + i) * z.h + iy) * z.w + ix])
                                            * f64::from(w[((o * z.cin + i) * 3 + kh) * 3 + kw]);
                                    }
                                }
                            }
                        }
                        y[((b * z.cout + o) * z.h + oy) * z.w + ox] = acc;
                    }
                }
            }
        }
        y
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        /// `<gather(x), m> = <x, scatter(m)>` for both transforms, any plane size (odd sizes leave partial
        /// tiles): the backward passes are the adjoints of the forward ones.
        #[test]
        fn scatter_is_the_adjoint_of_gather(b in 1usize..3, c in 1usize..4, h in 1usize..9, w in 1usize..9,
                                            seed in 0u64..1000) {
            let t = Tiles::new(b, c, h, w);
            let x = random(b * c * h * w, seed);
            let m = random(16 * c * t.count(), seed + 1);
            let lhs = dot(&gather(&x, t, &BT, 1), &m);
            let rhs = dot(&x, &scatter(&m, t, &BT, 1));
            prop_assert!((lhs - rhs).abs() <= 1e-4 * (1.0 + lhs.abs()), "input transform: {lhs} vs {rhs}");
            let lhs = dot(&gather(&x, t, &A, 0), &m);
            let rhs = dot(&x, &scatter(&m, t, &A, 0));
            prop_assert!((lhs - rhs).abs() <= 1e-4 * (1.0 + lhs.abs()), "output transform: {lhs} vs {rhs}");
        }

        /// `<U(w), dU> = <w, U^T(dU)>`.
        #[test]
        fn kernel_transforms_are_adjoint(pairs in 1usize..12, seed in 0u64..1000) {
            let w = random(9 * pairs, seed);
            let du = random(16 * pairs, seed + 7);
            let lhs = dot(&kernel_transform(&w, pairs), &du);
            let rhs = dot(&w, &kernel_transform_adjoint(&du, pairs));
            prop_assert!((lhs - rhs).abs() <= 1e-4 * (1.0 + lhs.abs()), "{lhs} vs {rhs}");
        }

        /// The Winograd forward pass equals the direct correlation (f64) for any size, odd ones included.
        #[test]
        fn forward_matches_the_direct_convolution(b in 1usize..3, cin in 1usize..4, cout in 1usize..4,
                                                  h in 1usize..8, w in 1usize..8, seed in 0u64..1000) {
            let z = Sizes { b, cin, cout, h, w };
            let x = random(b * cin * h * w, seed);
            let k = random(cout * cin * 9, seed + 3);
            let y = forward(&f32_tensor(x.clone(), [b, cin, h, w]), &f32_tensor(k.clone(), [cout, cin, 3, 3]), z);
            let y: Vec<f32> = with_values(&y, <[f32]>::to_vec);
            let want = direct(&x, &k, z);
            for (i, (got, want)) in y.iter().zip(&want).enumerate() {
                prop_assert!((f64::from(*got) - want).abs() < 1e-5 * (1.0 + want.abs()), "at {i}: {got} vs {want}");
            }
        }
    }

    /// The transforms' coefficients reproduce the 1D F(2, 3) identity `y_o = sum_k d_{o + k} g_k`.
    #[test]
    fn one_dimensional_identity() {
        let d = [0.3f32, -1.2, 2.5, 0.7];
        let g = [1.5f32, -0.5, 2.0];
        let bd: Vec<f32> = (0..4).map(|r| (0..4).map(|i| BT[r][i] * d[i]).sum()).collect();
        let gg: Vec<f32> = (0..4).map(|r| (0..3).map(|i| G[r][i] * g[i]).sum()).collect();
        for o in 0..2 {
            let y: f32 = (0..4).map(|r| A[r][o] * bd[r] * gg[r]).sum();
            let want: f32 = (0..3).map(|k| d[o + k] * g[k]).sum();
            assert!((y - want).abs() < 1e-6, "output {o}: {y} vs {want}");
        }
    }
}
