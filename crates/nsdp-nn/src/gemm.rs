//! The matrix product every layer runs on: `C = A Wᵀ + b` (optionally ReLU'd), with `W` packed once at load.
//!
//! `W` is packed once into panels `[panel][k][width]` (zero-padded), the panel width a multiple of 16 chosen
//! per layer to compute the fewest padded columns (80 for the model's 80-wide layers, 48 for its 40-wide ones:
//! a fixed 32 computed 96 and 64 columns for them). On x86-64 with AVX-512 an in-house kernel computes a whole
//! panel for 5–12 rows per step (`width / 16` vectors × rows ≤ 25 accumulators), with the bias and ReLU fused
//! in; with AVX2+FMA but no AVX-512 another computes 6 rows × 16 columns per step from the same panels. Both
//! start each output
//! at its bias and add one fused multiply-add per `k` in order, so they give the same bits. Elsewhere, for
//! strided inputs, or with `NSDP_PORTABLE` set ([`crate::simd`]), `ndarray`'s `general_mat_mul` does the same
//! product (rounded differently: it adds the bias last). Each output element is one sequential sum over `k`,
//! independent of how rows are chunked, so results never depend on the thread count.

use ndarray::linalg::general_mat_mul;
use ndarray::{Array2, ArrayView2, ArrayViewMut2};

/// Floats per AVX-512 vector: panel widths are multiples of it.
const LANES: usize = 16;
/// The widest panel, in vectors.
const MAX_VECTORS: usize = 5;

/// The panel width for `n` outputs: 16 up to 16 outputs, else the multiple of 16 from 32 to 80 that pads `n`
/// the least (the wider on a tie, for fewer passes over the input; one-vector panels load a weight vector per
/// row and `k` where wider ones share it, so they serve only the narrowest layers).
fn panel_width(n: usize) -> usize {
    if n <= LANES {
        return LANES;
    }
    (2..=MAX_VECTORS).map(|v| v * LANES).min_by_key(|&w| (n.div_ceil(w) * w, usize::MAX - w)).expect("widths")
}

/// The weights `[out, in]` and bias of a linear layer, plus the panel packing of the fast kernel.
#[derive(Debug, Clone)]
pub struct PackedLinear {
    w: Array2<f32>,
    bias: Vec<f32>,
    /// Columns per panel ([`panel_width`]).
    width: usize,
    /// `[ceil(out / width)][in][width]`, zero-padded past `out`.
    panels: Vec<f32>,
    /// `bias` zero-padded to a multiple of `width`.
    padded_bias: Vec<f32>,
}

impl PackedLinear {
    /// Packs `w` (`[out, in]`) and `bias` (`out` values). Panics when `bias` has not `out` values.
    pub fn new(w: Array2<f32>, bias: Vec<f32>) -> Self {
        assert_eq!(bias.len(), w.nrows(), "PackedLinear: {} bias values for {} outputs", bias.len(), w.nrows());
        let (n, k) = w.dim();
        let width = panel_width(n);
        let np = n.div_ceil(width);
        let mut panels = vec![0.0; np * k * width];
        for j in 0..n {
            let (p, c) = (j / width, j % width);
            for q in 0..k {
                panels[(p * k + q) * width + c] = w[[j, q]];
            }
        }
        let mut padded_bias = bias.clone();
        padded_bias.resize(np * width, 0.0);
        PackedLinear { w, bias, width, panels, padded_bias }
    }

    /// The weights, `[out, in]`.
    pub fn weights(&self) -> &Array2<f32> {
        &self.w
    }

    /// The bias.
    pub fn bias(&self) -> &[f32] {
        &self.bias
    }

    /// `out = a Wᵀ + b`, then `max(·, 0)` when `relu`. `a` is `[m, in]`, `out` is `[m, out]`; other shapes
    /// panic (checked in every build: the fast kernel writes through raw pointers).
    pub fn apply(&self, a: ArrayView2<f32>, out: ArrayViewMut2<f32>, relu: bool) {
        let (n, k) = self.w.dim();
        assert_eq!(a.ncols(), k, "PackedLinear::apply: input has {} columns, the layer takes {k}", a.ncols());
        assert_eq!(out.dim(), (a.nrows(), n), "PackedLinear::apply: output shape for {} rows × {n}", a.nrows());
        #[cfg(target_arch = "x86_64")]
        {
            let unit = a.strides()[1] == 1 && out.strides()[1] == 1 && a.strides()[0] >= 0 && out.strides()[0] >= 0;
            if unit && crate::simd::avx512() {
                // SAFETY: AVX-512F is present (`simd::avx512` detected it). The asserts above make `a` [m, k]
                // and `out` [m, n] for this layer's packed [n, k] weights; with unit column strides and
                // non-negative row strides, element (i, q) of a view is at `ptr + i * row_stride + q`, which is
                // every address the kernel reads (`a`, q < k) or writes (`out`, masked to columns < n).
                unsafe { avx512::linear(self, a, out, relu) };
                return;
            }
            if unit && crate::simd::avx2() {
                // SAFETY: AVX2 and FMA are present (`simd::avx2` detected both); the shapes and strides are
                // those of the AVX-512 call above, the same contract (see `avx2::linear`).
                unsafe { avx2::linear(self, a, out, relu) };
                return;
            }
        }
        self.apply_portable(a, out, relu)
    }

    /// [`PackedLinear::apply`] without the SIMD kernels (shapes as there).
    fn apply_portable(&self, a: ArrayView2<f32>, mut out: ArrayViewMut2<f32>, relu: bool) {
        let dim = out.raw_dim();
        let bias = ArrayView2::from_shape((1, self.bias.len()), &self.bias).expect("bias row");
        out.assign(&bias.broadcast(dim).expect("bias width"));
        general_mat_mul(1.0, &a, &self.w.t(), 1.0, &mut out);
        if relu {
            out.mapv_inplace(|v| v.max(0.0));
        }
    }
}

/// One microkernel call's operands: `k` products of rows of `a` (`lda` apart) with the packed weights at `b`
/// (`ldb` floats apart per `k`: the panel width; the AVX-512 kernel reads the whole panel, the AVX2 kernel 16
/// of its columns), plus `bias`, into `cols` columns of `c` (`ldc` apart), ReLU'd when `relu`.
#[cfg(target_arch = "x86_64")]
struct Tile {
    k: usize,
    a: *const f32,
    lda: usize,
    b: *const f32,
    ldb: usize,
    bias: *const f32,
    c: *mut f32,
    ldc: usize,
    cols: usize,
    relu: bool,
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    use ndarray::{ArrayView2, ArrayViewMut2};

    use super::{PackedLinear, Tile, LANES};

    /// Rows per step for a panel of `V` vectors: `V × rows` accumulators (at most 25) plus `V` weight vectors
    /// and a broadcast fit the 32 registers.
    const fn rows_for(v: usize) -> usize {
        match v {
            1 | 2 => 12,
            3 => 8,
            4 => 6,
            _ => 5,
        }
    }

    /// # Safety
    /// AVX-512F must be available; `a` is `[m, k]` and `out` `[m, n]` for `pl`'s `[n, k]` weights, both with
    /// unit column stride and non-negative row stride.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn linear(pl: &PackedLinear, a: ArrayView2<f32>, out: ArrayViewMut2<f32>, relu: bool) {
        match pl.width / LANES {
            1 => panels::<1>(pl, a, out, relu),
            2 => panels::<2>(pl, a, out, relu),
            3 => panels::<3>(pl, a, out, relu),
            4 => panels::<4>(pl, a, out, relu),
            _ => panels::<5>(pl, a, out, relu),
        }
    }

    /// [`linear`] for panels of `V` vectors (`pl.width == 16 V`).
    #[target_feature(enable = "avx512f")]
    unsafe fn panels<const V: usize>(pl: &PackedLinear, a: ArrayView2<f32>, mut out: ArrayViewMut2<f32>, relu: bool) {
        let (m, k) = a.dim();
        let (n, width) = (pl.w.nrows(), pl.width);
        let (lda, ldc) = (a.strides()[0] as usize, out.strides()[0] as usize);
        let (ap, cp) = (a.as_ptr(), out.as_mut_ptr());
        let step = const { rows_for(V) };
        let mut row = 0;
        while row < m {
            let rows = step.min(m - row);
            for p in 0..n.div_ceil(width) {
                let args = Tile {
                    k,
                    a: ap.add(row * lda),
                    lda,
                    b: pl.panels.as_ptr().add(p * k * width),
                    ldb: width,
                    bias: pl.padded_bias.as_ptr().add(p * width),
                    c: cp.add(row * ldc + p * width),
                    ldc,
                    cols: width.min(n - p * width),
                    relu,
                };
                match rows {
                    12 => tile::<V, 12>(&args),
                    11 => tile::<V, 11>(&args),
                    10 => tile::<V, 10>(&args),
                    9 => tile::<V, 9>(&args),
                    8 => tile::<V, 8>(&args),
                    7 => tile::<V, 7>(&args),
                    6 => tile::<V, 6>(&args),
                    5 => tile::<V, 5>(&args),
                    4 => tile::<V, 4>(&args),
                    3 => tile::<V, 3>(&args),
                    2 => tile::<V, 2>(&args),
                    _ => tile::<V, 1>(&args),
                }
            }
            row += rows;
        }
    }

    /// `R` rows × `V` vectors of columns: accumulators start at the bias, one FMA per row and vector per `k`.
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn tile<const V: usize, const R: usize>(t: &Tile) {
        let mut acc = [[_mm512_setzero_ps(); V]; R];
        for v in 0..V {
            let b = _mm512_loadu_ps(t.bias.add(v * LANES));
            for row in acc.iter_mut() {
                row[v] = b;
            }
        }
        for q in 0..t.k {
            let mut w = [_mm512_setzero_ps(); V];
            for (v, wv) in w.iter_mut().enumerate() {
                *wv = _mm512_loadu_ps(t.b.add(q * t.ldb + v * LANES));
            }
            for (i, row) in acc.iter_mut().enumerate() {
                let x = _mm512_set1_ps(*t.a.add(i * t.lda + q));
                for v in 0..V {
                    row[v] = _mm512_fmadd_ps(x, w[v], row[v]);
                }
            }
        }
        if t.relu {
            let z = _mm512_setzero_ps();
            for row in acc.iter_mut() {
                for x in row.iter_mut() {
                    *x = _mm512_max_ps(*x, z);
                }
            }
        }
        for (i, row) in acc.iter().enumerate() {
            let c = t.c.add(i * t.ldc);
            for (v, x) in row.iter().enumerate() {
                let lanes = t.cols.saturating_sub(v * LANES).min(LANES);
                if lanes == LANES {
                    _mm512_storeu_ps(c.add(v * LANES), *x);
                } else if lanes > 0 {
                    _mm512_mask_storeu_ps(c.add(v * LANES), ((1u32 << lanes) - 1) as __mmask16, *x);
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    use ndarray::{ArrayView2, ArrayViewMut2};

    use super::{PackedLinear, Tile, LANES};

    /// Rows per step: 6 rows × 2 vectors = 12 accumulators, plus 2 weight vectors and a broadcast, fill 15 of
    /// the 16 registers.
    const MR: usize = 6;
    /// Columns per step: 16 of a packed panel's.
    const HALF: usize = LANES;

    /// # Safety
    /// AVX2 and FMA must be available; `a` is `[m, k]` and `out` `[m, n]` for `pl`'s `[n, k]` weights, both
    /// with unit column stride and non-negative row stride.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn linear(pl: &PackedLinear, a: ArrayView2<f32>, mut out: ArrayViewMut2<f32>, relu: bool) {
        let (m, k) = a.dim();
        let (n, width) = (pl.w.nrows(), pl.width);
        let (lda, ldc) = (a.strides()[0] as usize, out.strides()[0] as usize);
        let (ap, cp) = (a.as_ptr(), out.as_mut_ptr());
        let mut row = 0;
        while row < m {
            let rows = MR.min(m - row);
            for c0 in (0..n).step_by(HALF) {
                // Columns c0 .. c0 + 16 are in panel p at offset c0 % width of each of its k-rows.
                let p = c0 / width;
                let args = Tile {
                    k,
                    a: ap.add(row * lda),
                    lda,
                    b: pl.panels.as_ptr().add(p * k * width + c0 % width),
                    ldb: width,
                    bias: pl.padded_bias.as_ptr().add(c0),
                    c: cp.add(row * ldc + c0),
                    ldc,
                    cols: HALF.min(n - c0),
                    relu,
                };
                match rows {
                    6 => tile::<6>(&args),
                    5 => tile::<5>(&args),
                    4 => tile::<4>(&args),
                    3 => tile::<3>(&args),
                    2 => tile::<2>(&args),
                    _ => tile::<1>(&args),
                }
            }
            row += rows;
        }
    }

    /// `R` rows × 16 columns: accumulators start at the bias, one FMA per row and vector per `k`.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn tile<const R: usize>(t: &Tile) {
        let b0 = _mm256_loadu_ps(t.bias);
        let b1 = _mm256_loadu_ps(t.bias.add(8));
        let mut lo = [b0; R];
        let mut hi = [b1; R];
        for q in 0..t.k {
            let w0 = _mm256_loadu_ps(t.b.add(q * t.ldb));
            let w1 = _mm256_loadu_ps(t.b.add(q * t.ldb + 8));
            for i in 0..R {
                let x = _mm256_broadcast_ss(&*t.a.add(i * t.lda + q));
                lo[i] = _mm256_fmadd_ps(x, w0, lo[i]);
                hi[i] = _mm256_fmadd_ps(x, w1, hi[i]);
            }
        }
        if t.relu {
            let z = _mm256_setzero_ps();
            for i in 0..R {
                lo[i] = _mm256_max_ps(lo[i], z);
                hi[i] = _mm256_max_ps(hi[i], z);
            }
        }
        if t.cols == HALF {
            for i in 0..R {
                let c = t.c.add(i * t.ldc);
                _mm256_storeu_ps(c, lo[i]);
                _mm256_storeu_ps(c.add(8), hi[i]);
            }
        } else {
            // Lane j of a mask is all ones when column j (of 16) is inside the output: masked-off lanes are
            // neither written nor checked for faults.
            let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
            let m0 = _mm256_cmpgt_epi32(_mm256_set1_epi32(t.cols as i32), lane);
            let m1 = _mm256_cmpgt_epi32(_mm256_set1_epi32(t.cols as i32 - 8), lane);
            for i in 0..R {
                let c = t.c.add(i * t.ldc);
                _mm256_maskstore_ps(c, m0, lo[i]);
                _mm256_maskstore_ps(c.add(8), m1, hi[i]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array2;

    fn reference(a: &Array2<f32>, w: &Array2<f32>, b: &[f32], relu: bool) -> Array2<f32> {
        let mut out = a.dot(&w.t());
        for mut r in out.rows_mut() {
            for (v, bb) in r.iter_mut().zip(b) {
                *v += bb;
                if relu {
                    *v = v.max(0.0);
                }
            }
        }
        out
    }

    #[test]
    fn packed_product_matches_naive_for_ragged_shapes() {
        let mut seed = 1u64;
        let mut next = || {
            seed = nsdp_geom::splitmix64(seed);
            (seed >> 40) as f32 / (1u64 << 24) as f32 - 0.5
        };
        for &(m, k, n) in &[(1, 3, 5), (13, 7, 33), (25, 200, 200), (12, 256, 768), (7, 120, 3), (40, 4, 120)] {
            let a = Array2::from_shape_fn((m, k), |_| next());
            let w = Array2::from_shape_fn((n, k), |_| next());
            let b: Vec<f32> = (0..n).map(|_| next()).collect();
            let pl = PackedLinear::new(w.clone(), b.clone());
            for relu in [false, true] {
                let mut out = Array2::from_elem((m, n), f32::NAN);
                pl.apply(a.view(), out.view_mut(), relu);
                let want = reference(&a, &w, &b, relu);
                let err = (&out - &want).iter().fold(0.0f32, |e, v| e.max(v.abs()));
                assert!(err < 1e-4, "{m}x{k}x{n} relu={relu}: {err}");
            }
        }
    }

    fn random_layer(seed: u64, m: usize, k: usize, n: usize) -> (Array2<f32>, PackedLinear) {
        let mut seed = seed;
        let mut next = || {
            seed = nsdp_geom::splitmix64(seed);
            (seed >> 40) as f32 / (1u64 << 24) as f32 - 0.5
        };
        let a = Array2::from_shape_fn((m, k), |_| next());
        let pl = PackedLinear::new(Array2::from_shape_fn((n, k), |_| next()), (0..n).map(|_| next()).collect());
        (a, pl)
    }

    /// Every panel width (16 … 80) and ragged row counts for each one's rows per step.
    const SHAPES: [(usize, usize, usize); 14] = [
        (1, 3, 5),
        (13, 7, 33),
        (25, 200, 200),
        (12, 256, 768),
        (7, 120, 3),
        (0, 4, 8),
        (6, 16, 48),
        (19, 0, 9),
        (23, 80, 80),
        (17, 40, 40),
        (11, 64, 64),
        (9, 80, 79),
        (31, 3, 80),
        (14, 5, 120),
    ];

    #[test]
    fn panel_widths_pad_the_least() {
        let widths: Vec<_> = [1, 3, 16, 17, 32, 40, 48, 64, 80, 96, 120, 200, 768].map(panel_width).into();
        assert_eq!(widths, [16, 16, 16, 32, 32, 48, 48, 64, 80, 48, 64, 32, 64]);
    }

    fn fast_and_portable_products_agree(fast: crate::simd::Kernels) {
        if let Some(why) = crate::simd::no_comparison(fast) {
            println!("skipped the {} vs portable comparison: {why}", fast.name());
            return;
        }
        for (s, &(m, k, n)) in SHAPES.iter().enumerate() {
            let (a, pl) = random_layer(3 + s as u64, m, k, n);
            for relu in [false, true] {
                let (mut fast, mut portable) = (Array2::zeros((m, n)), Array2::zeros((m, n)));
                pl.apply(a.view(), fast.view_mut(), relu);
                pl.apply_portable(a.view(), portable.view_mut(), relu);
                let err = (&fast - &portable).iter().fold(0.0f32, |e, v| e.max(v.abs()));
                assert!(err < 1e-4, "{m}x{k}x{n} relu={relu}: {err}");
            }
        }
    }

    #[test]
    fn avx512_and_portable_products_agree() {
        fast_and_portable_products_agree(crate::simd::Kernels::Avx512);
    }

    #[test]
    fn avx2_and_portable_products_agree() {
        fast_and_portable_products_agree(crate::simd::Kernels::Avx2);
    }

    /// Both SIMD kernels compute `bias + Σ_q a_q w_q` as one fused multiply-add per `q`, in order, so they
    /// agree with that scalar sum (and therefore with each other) bit for bit. Each kernel the CPU has is
    /// called directly, so an AVX-512 machine checks the AVX2 kernel too.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn simd_products_are_the_sequential_fused_sum_exactly() {
        let avx512 = is_x86_feature_detected!("avx512f");
        let avx2 = is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma");
        for (name, present) in [("AVX-512", avx512), ("AVX2+FMA", avx2)] {
            if !present {
                println!("skipped the exact {name} product test: this CPU lacks it");
                continue;
            }
            for (s, &(m, k, n)) in SHAPES.iter().enumerate() {
                let (a, pl) = random_layer(11 + s as u64, m, k, n);
                for relu in [false, true] {
                    let mut out = Array2::zeros((m, n));
                    // SAFETY: the feature was detected above; `a` is [m, k] and `out` [m, n] for this layer,
                    // both in standard layout.
                    unsafe {
                        match name {
                            "AVX-512" => avx512::linear(&pl, a.view(), out.view_mut(), relu),
                            _ => avx2::linear(&pl, a.view(), out.view_mut(), relu),
                        }
                    }
                    for i in 0..m {
                        for j in 0..n {
                            let sum = (0..k).fold(pl.bias[j], |acc, q| a[[i, q]].mul_add(pl.w[[j, q]], acc));
                            let want = if relu { sum.max(0.0) } else { sum };
                            assert_eq!(out[[i, j]].to_bits(), want.to_bits(), "{name} {m}x{k}x{n} at ({i}, {j})");
                        }
                    }
                }
            }
        }
    }

    /// Rows computed in chunks of any size, on any number of threads, are the rows computed all at once.
    #[test]
    fn products_do_not_depend_on_row_chunks_or_threads() {
        let (a, pl) = random_layer(5, 301, 200, 200);
        let mut whole = Array2::zeros((301, 200));
        pl.apply(a.view(), whole.view_mut(), true);
        for (threads, rows) in [(1, 1), (2, 7), (2, 64), (1, 256)] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let mut chunked = Array2::zeros((301, 200));
            pool.install(|| {
                use ndarray::parallel::prelude::*;
                chunked.axis_chunks_iter_mut(ndarray::Axis(0), rows).into_par_iter().enumerate().for_each(
                    |(c, out)| {
                        let first = c * rows;
                        pl.apply(a.slice(ndarray::s![first..first + out.nrows(), ..]), out, true)
                    },
                );
            });
            assert_eq!(chunked, whole, "{threads} threads, chunks of {rows} rows ({})", crate::simd::kernels().name());
        }
    }

    #[test]
    #[should_panic(expected = "output shape")]
    fn a_wrong_output_shape_panics_in_release_builds_too() {
        let pl = PackedLinear::new(Array2::zeros((40, 4)), vec![0.0; 40]);
        let mut out = Array2::zeros((3, 8)); // 40 columns wanted: the fast kernel would write past the buffer
        pl.apply(Array2::zeros((3, 4)).view(), out.view_mut(), false);
    }

    #[test]
    #[should_panic(expected = "input has 3 columns")]
    fn a_wrong_input_width_panics_in_release_builds_too() {
        let pl = PackedLinear::new(Array2::zeros((8, 64)), vec![0.0; 8]);
        pl.apply(Array2::zeros((2, 3)).view(), Array2::zeros((2, 8)).view_mut(), false);
    }

    #[test]
    fn strided_output_columns_outside_the_view_are_untouched() {
        let a = Array2::from_elem((3, 4), 1.0f32);
        let w = Array2::from_elem((5, 4), 1.0f32);
        let pl = PackedLinear::new(w, vec![0.0; 5]);
        let mut big = Array2::from_elem((3, 9), -7.0f32);
        pl.apply(a.view(), big.slice_mut(ndarray::s![.., 2..7]), false);
        for r in big.rows() {
            assert_eq!(r.to_vec(), vec![-7.0, -7.0, 4.0, 4.0, 4.0, 4.0, 4.0, -7.0, -7.0]);
        }
    }
}
