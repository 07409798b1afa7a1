//! The few numeric kernels every layer is built from.

use ndarray::{ArrayView2, ArrayViewMut2};

/// `dst[r] = table[idx[r]] + delta[r]` for rows of width `d`: token values `v_j + δ`, or the decoder's
/// precomputed `(query − k_j) + δ`.
pub fn gather_add(dst: &mut [f32], idx: &[u32], table: &[f32], delta: &[f32], d: usize) {
    for ((o, dl), &j) in dst.chunks_exact_mut(d).zip(delta.chunks_exact(d)).zip(idx) {
        let t = &table[j as usize * d..(j as usize + 1) * d];
        for c in 0..d {
            o[c] = t[c] + dl[c];
        }
    }
}

/// `dst[r] = (query[r / k] − keys[idx[r]]) + delta[r]`: the argument of `fc_gamma` for `k` tokens per centre.
pub fn gather_query_minus_key(
    dst: &mut [f32],
    idx: &[u32],
    k: usize,
    query: &[f32],
    keys: &[f32],
    delta: &[f32],
    d: usize,
) {
    for (r, ((o, dl), &j)) in dst.chunks_exact_mut(d).zip(delta.chunks_exact(d)).zip(idx).enumerate() {
        let q = &query[(r / k) * d..(r / k + 1) * d];
        let t = &keys[j as usize * d..(j as usize + 1) * d];
        for c in 0..d {
            o[c] = (q[c] - t[c]) + dl[c];
        }
    }
}

/// `x = max(x, 0)`.
pub fn relu_inplace(mut x: ArrayViewMut2<f32>) {
    x.mapv_inplace(|v| v.max(0.0));
}

/// Vector attention's reduction (SPEC 2): for each centre `i` with `k` token rows `i*k .. i*k+k`,
/// `out_i = Σ_j softmax_j(logits_ij) ⊙ values_ij`, softmax over tokens separately per channel.
/// `extra` adds one more token with the same logits and values for every centre (the decoder's global token).
/// Shapes: `out` `[n, d]`, `logits` and `values` `[n·k, d]`, `k ≥ 1`, `extra` two slices of `d`; all
/// contiguous. Anything else panics (checked in every build: the fast kernel reads through raw pointers).
pub fn softmax_weighted_sum(
    logits: ArrayView2<f32>,
    values: ArrayView2<f32>,
    k: usize,
    extra: Option<(&[f32], &[f32])>,
    out: ArrayViewMut2<f32>,
    scratch: &mut Vec<f32>,
) {
    let (n, d) = out.dim();
    let tokens = n.checked_mul(k).filter(|_| k >= 1);
    assert!(
        tokens.is_some_and(|t| logits.dim() == (t, d) && values.dim() == (t, d)),
        "softmax_weighted_sum: logits {:?} and values {:?} must be [{n} × {k}, {d}] with k ≥ 1",
        logits.dim(),
        values.dim()
    );
    if let Some((l, v)) = extra {
        assert!(l.len() == d && v.len() == d, "softmax_weighted_sum: the extra token must have {d} channels");
    }
    #[cfg(target_arch = "x86_64")]
    {
        let contiguous = logits.is_standard_layout() && values.is_standard_layout() && out.is_standard_layout();
        if contiguous && d > 0 && crate::simd::avx512() {
            // SAFETY: AVX-512F is present (`simd::avx512` detected it); the asserts above and the standard
            // layouts are the kernel's contract (see `avx512::softmax_weighted_sum`).
            unsafe { avx512::softmax_weighted_sum(logits, values, k, extra, out) };
            return;
        }
        if contiguous && d > 0 && crate::simd::avx2() {
            // SAFETY: AVX2 and FMA are present (`simd::avx2` detected both); the asserts above and the
            // standard layouts are the kernel's contract (see `avx2::softmax_weighted_sum`).
            unsafe { avx2::softmax_weighted_sum(logits, values, k, extra, out) };
            return;
        }
    }
    softmax_weighted_sum_scalar(logits, values, k, extra, out, scratch)
}

fn softmax_weighted_sum_scalar(
    logits: ArrayView2<f32>,
    values: ArrayView2<f32>,
    k: usize,
    extra: Option<(&[f32], &[f32])>,
    mut out: ArrayViewMut2<f32>,
    scratch: &mut Vec<f32>,
) {
    let d = logits.ncols();
    let logits = logits.as_slice().expect("contiguous logits");
    let values = values.as_slice().expect("contiguous values");
    scratch.resize(2 * d, 0.0);
    let (max, denom) = scratch.split_at_mut(d);
    for (i, mut o) in out.rows_mut().into_iter().enumerate() {
        let o = o.as_slice_mut().expect("contiguous output");
        let rows = i * k..(i + 1) * k;
        let row = |j: usize| &logits[j * d..(j + 1) * d];
        max.copy_from_slice(extra.map(|(l, _)| l).unwrap_or(row(rows.start)));
        for j in rows.clone() {
            for (m, &a) in max.iter_mut().zip(row(j)) {
                *m = m.max(a);
            }
        }
        denom.fill(0.0);
        o.fill(0.0);
        let mut accumulate = |a: &[f32], v: &[f32]| {
            for c in 0..d {
                let e = (a[c] - max[c]).exp();
                denom[c] += e;
                o[c] += e * v[c];
            }
        };
        for j in rows {
            accumulate(row(j), &values[j * d..(j + 1) * d]);
        }
        if let Some((l, v)) = extra {
            accumulate(l, v);
        }
        for (v, &s) in o.iter_mut().zip(denom.iter()) {
            *v /= s;
        }
    }
}

/// exp's argument reduction in the SIMD kernels, r = x − n·ln 2: ln 2 as a high part (exact times any n in
/// range) and the rest.
#[cfg(target_arch = "x86_64")]
const LN2_HI: f64 = 0.693_147_180_369_123_8;
#[cfg(target_arch = "x86_64")]
const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
/// e^r's Taylor coefficients from 1/9! down to 1, in Horner's order.
#[cfg(target_arch = "x86_64")]
const EXP_TAYLOR: [f64; 10] =
    [1.0 / 362_880.0, 1.0 / 40_320.0, 1.0 / 5_040.0, 1.0 / 720.0, 1.0 / 120.0, 1.0 / 24.0, 1.0 / 6.0, 0.5, 1.0, 1.0];

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    use ndarray::{ArrayView2, ArrayViewMut2};

    use super::{EXP_TAYLOR, LN2_HI, LN2_LO};

    /// `e^x` for `x <= 0` (softmax arguments after the max is subtracted), correctly rounded to float32 in all
    /// but rare halfway cases: evaluated in float64 (reduction `x = n ln2 + r`, degree-9 Taylor polynomial of
    /// `e^r`, relative error < 1e-11), then rounded once, as libm's `expf` does. A float32 polynomial (1 ulp)
    /// rounds differently often enough to flip near-tied anchor choices downstream.
    #[target_feature(enable = "avx512f")]
    #[inline]
    pub unsafe fn exp(x: __m512) -> __m512 {
        let x = _mm512_max_ps(x, _mm512_set1_ps(-104.0));
        let lo = exp_f64(_mm512_cvtps_pd(_mm512_castps512_ps256(x)));
        let hi = exp_f64(_mm512_cvtps_pd(_mm256_castpd_ps(_mm512_extractf64x4_pd::<1>(_mm512_castps_pd(x)))));
        let lo = _mm512_castps256_ps512(_mm512_cvtpd_ps(lo));
        _mm512_castpd_ps(_mm512_insertf64x4::<1>(_mm512_castps_pd(lo), _mm256_castps_pd(_mm512_cvtpd_ps(hi))))
    }

    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn exp_f64(x: __m512d) -> __m512d {
        let n = _mm512_roundscale_pd::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(_mm512_mul_pd(
            x,
            _mm512_set1_pd(std::f64::consts::LOG2_E),
        ));
        let r = _mm512_fnmadd_pd(n, _mm512_set1_pd(LN2_HI), x);
        let r = _mm512_fnmadd_pd(n, _mm512_set1_pd(LN2_LO), r);
        let mut p = _mm512_set1_pd(EXP_TAYLOR[0]);
        for &c in &EXP_TAYLOR[1..] {
            p = _mm512_fmadd_pd(p, r, _mm512_set1_pd(c));
        }
        _mm512_scalef_pd(p, n)
    }

    /// # Safety
    /// AVX-512F must be available. `out` is `[n, d]`, `logits` and `values` are `[n·k, d]` with `k ≥ 1`,
    /// all three in standard layout, and `extra`'s slices have `d` values. Then every masked load of
    /// channels `c .. min(c + 16, d)` of token row `j < n·k` (or of `extra`) and every masked store to row
    /// `i < n` of `out` stays inside its buffer; masked-off lanes are neither read nor written.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn softmax_weighted_sum(
        logits: ArrayView2<f32>,
        values: ArrayView2<f32>,
        k: usize,
        extra: Option<(&[f32], &[f32])>,
        mut out: ArrayViewMut2<f32>,
    ) {
        let d = logits.ncols();
        let (l, v) = (logits.as_slice().expect("contiguous"), values.as_slice().expect("contiguous"));
        assert!(out.ncols() == d && l.len() == out.nrows() * k * d && v.len() == l.len());
        let o = out.as_slice_mut().expect("contiguous output");
        for i in 0..o.len() / d {
            for c in (0..d).step_by(16) {
                let mask: __mmask16 = if d - c >= 16 { 0xffff } else { ((1u32 << (d - c)) - 1) as u16 };
                let at = |s: &[f32], j: usize| _mm512_maskz_loadu_ps(mask, s.as_ptr().add(j * d + c));
                let rows = i * k..(i + 1) * k;
                let mut m = match extra {
                    Some((el, _)) => _mm512_maskz_loadu_ps(mask, el.as_ptr().add(c)),
                    None => at(l, rows.start),
                };
                for j in rows.clone() {
                    m = _mm512_max_ps(m, at(l, j));
                }
                let (mut den, mut acc) = (_mm512_setzero_ps(), _mm512_setzero_ps());
                for j in rows {
                    let e = exp(_mm512_sub_ps(at(l, j), m));
                    den = _mm512_add_ps(den, e);
                    acc = _mm512_fmadd_ps(e, at(v, j), acc);
                }
                if let Some((el, ev)) = extra {
                    let e = exp(_mm512_sub_ps(_mm512_maskz_loadu_ps(mask, el.as_ptr().add(c)), m));
                    den = _mm512_add_ps(den, e);
                    acc = _mm512_fmadd_ps(e, _mm512_maskz_loadu_ps(mask, ev.as_ptr().add(c)), acc);
                }
                let res = _mm512_div_ps(acc, _mm512_mask_blend_ps(mask, _mm512_set1_ps(1.0), den));
                _mm512_mask_storeu_ps(o.as_mut_ptr().add(i * d + c), mask, res);
            }
        }
    }
}

/// The AVX-512 kernel's arithmetic in 8-wide AVX2+FMA: the same exp (float64, rounded once) and the same
/// order of operations, so on the same inputs both give the same bits.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    use ndarray::{ArrayView2, ArrayViewMut2};

    use super::{EXP_TAYLOR, LN2_HI, LN2_LO};

    /// `e^x` for `x <= 0`, as [`super::avx512::exp`]: float64 reduction and polynomial, rounded once.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    pub unsafe fn exp(x: __m256) -> __m256 {
        let x = _mm256_max_ps(x, _mm256_set1_ps(-104.0));
        let lo = exp_f64(_mm256_cvtps_pd(_mm256_castps256_ps128(x)));
        let hi = exp_f64(_mm256_cvtps_pd(_mm256_extractf128_ps::<1>(x)));
        _mm256_insertf128_ps::<1>(_mm256_castps128_ps256(_mm256_cvtpd_ps(lo)), _mm256_cvtpd_ps(hi))
    }

    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn exp_f64(x: __m256d) -> __m256d {
        let n = _mm256_round_pd::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(_mm256_mul_pd(
            x,
            _mm256_set1_pd(std::f64::consts::LOG2_E),
        ));
        let r = _mm256_fnmadd_pd(n, _mm256_set1_pd(LN2_HI), x);
        let r = _mm256_fnmadd_pd(n, _mm256_set1_pd(LN2_LO), r);
        let mut p = _mm256_set1_pd(EXP_TAYLOR[0]);
        for &c in &EXP_TAYLOR[1..] {
            p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(c));
        }
        // p · 2ⁿ, exact: n is an integer in [-151, 0] (x >= -104), so 2ⁿ is a normal float64 built from its
        // exponent bits, and p · 2ⁿ stays normal (what AVX-512's scalef computes).
        let bits = _mm256_slli_epi64::<52>(_mm256_add_epi64(
            _mm256_cvtepi32_epi64(_mm256_cvtpd_epi32(n)),
            _mm256_set1_epi64x(1023),
        ));
        _mm256_mul_pd(p, _mm256_castsi256_pd(bits))
    }

    /// # Safety
    /// AVX2 and FMA must be available. `out` is `[n, d]`, `logits` and `values` are `[n·k, d]` with `k ≥ 1`,
    /// all three in standard layout, and `extra`'s slices have `d` values. Then every masked load of
    /// channels `c .. min(c + 8, d)` of token row `j < n·k` (or of `extra`) and every masked store to row
    /// `i < n` of `out` stays inside its buffer; masked-off lanes are neither read nor written.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn softmax_weighted_sum(
        logits: ArrayView2<f32>,
        values: ArrayView2<f32>,
        k: usize,
        extra: Option<(&[f32], &[f32])>,
        mut out: ArrayViewMut2<f32>,
    ) {
        let d = logits.ncols();
        let (l, v) = (logits.as_slice().expect("contiguous"), values.as_slice().expect("contiguous"));
        assert!(out.ncols() == d && l.len() == out.nrows() * k * d && v.len() == l.len());
        let o = out.as_slice_mut().expect("contiguous output");
        let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        for i in 0..o.len() / d {
            for c in (0..d).step_by(8) {
                let mask = _mm256_cmpgt_epi32(_mm256_set1_epi32((d - c).min(8) as i32), lane);
                let at = |s: &[f32], j: usize| _mm256_maskload_ps(s.as_ptr().add(j * d + c), mask);
                let rows = i * k..(i + 1) * k;
                let mut m = match extra {
                    Some((el, _)) => _mm256_maskload_ps(el.as_ptr().add(c), mask),
                    None => at(l, rows.start),
                };
                for j in rows.clone() {
                    m = _mm256_max_ps(m, at(l, j));
                }
                let (mut den, mut acc) = (_mm256_setzero_ps(), _mm256_setzero_ps());
                for j in rows {
                    let e = exp(_mm256_sub_ps(at(l, j), m));
                    den = _mm256_add_ps(den, e);
                    acc = _mm256_fmadd_ps(e, at(v, j), acc);
                }
                if let Some((el, ev)) = extra {
                    let e = exp(_mm256_sub_ps(_mm256_maskload_ps(el.as_ptr().add(c), mask), m));
                    den = _mm256_add_ps(den, e);
                    acc = _mm256_fmadd_ps(e, _mm256_maskload_ps(ev.as_ptr().add(c), mask), acc);
                }
                let res = _mm256_div_ps(acc, _mm256_blendv_ps(_mm256_set1_ps(1.0), den, _mm256_castsi256_ps(mask)));
                _mm256_maskstore_ps(o.as_mut_ptr().add(i * d + c), mask, res);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{array, Array2};

    #[test]
    fn softmax_weighted_sum_matches_hand_computation() {
        // one centre, two tokens, two channels
        let logits = array![[0.0f32, 1.0], [1.0, 1.0]];
        let values = array![[1.0f32, 2.0], [3.0, 4.0]];
        let mut out = Array2::zeros((1, 2));
        softmax_weighted_sum(logits.view(), values.view(), 2, None, out.view_mut(), &mut Vec::new());
        let w0 = 1.0 / (1.0 + 1f32.exp());
        assert!((out[[0, 0]] - (w0 * 1.0 + (1.0 - w0) * 3.0)).abs() < 1e-6);
        assert!((out[[0, 1]] - 3.0).abs() < 1e-6);
    }

    /// Worst relative error of a vector exp on softmax arguments `[-100, 0]`, lane 0 of each call.
    #[cfg(target_arch = "x86_64")]
    fn worst_exp_error(exp: impl Fn(f32) -> f32) -> f64 {
        let mut worst = 0.0f64;
        for i in 0..200_000 {
            let x = -(i as f32) * 5e-4;
            let want = (x as f64).exp();
            if want > 1e-37 {
                worst = worst.max(((exp(x) as f64 - want) / want).abs());
            }
        }
        worst
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn vector_exp_is_accurate_on_softmax_arguments() {
        use std::arch::x86_64::*;
        if crate::simd::avx512_detected() {
            let worst = worst_exp_error(|x| {
                let mut out = [0.0f32; 16];
                // SAFETY: AVX-512F detected above.
                unsafe { _mm512_storeu_ps(out.as_mut_ptr(), super::avx512::exp(_mm512_set1_ps(x))) };
                out[0]
            });
            assert!(worst < 6.2e-8, "AVX-512: worst relative error {worst:e} (more than half an ulp)");
        } else {
            println!("skipped the AVX-512 vector exp test: this CPU has no AVX-512F");
        }
        if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            let worst = worst_exp_error(|x| {
                let mut out = [0.0f32; 8];
                // SAFETY: AVX2 and FMA detected above.
                unsafe { _mm256_storeu_ps(out.as_mut_ptr(), super::avx2::exp(_mm256_set1_ps(x))) };
                out[0]
            });
            assert!(worst < 6.2e-8, "AVX2: worst relative error {worst:e} (more than half an ulp)");
        } else {
            println!("skipped the AVX2 vector exp test: this CPU has no AVX2+FMA");
        }
    }

    fn vector_and_scalar_paths_agree(fast: crate::simd::Kernels) {
        if let Some(why) = crate::simd::no_comparison(fast) {
            println!("skipped the {} vs portable comparison: {why}", fast.name());
            return;
        }
        for (n, k, d) in [(5, 7, 37), (3, 1, 8), (2, 16, 120), (4, 5, 3)] {
            let mut seed = 9u64;
            let mut next = || {
                seed = nsdp_geom::splitmix64(seed);
                ((seed >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 40.0
            };
            let logits = Array2::from_shape_fn((n * k, d), |_| next());
            let values = Array2::from_shape_fn((n * k, d), |_| next());
            let (el, ev): (Vec<f32>, Vec<f32>) = (0..d).map(|_| (next(), next())).unzip();
            for extra in [None, Some((el.as_slice(), ev.as_slice()))] {
                let mut fast = Array2::zeros((n, d));
                let mut slow = Array2::zeros((n, d));
                softmax_weighted_sum(logits.view(), values.view(), k, extra, fast.view_mut(), &mut Vec::new());
                softmax_weighted_sum_scalar(logits.view(), values.view(), k, extra, slow.view_mut(), &mut Vec::new());
                let err = (&fast - &slow).iter().fold(0.0f32, |e, v| e.max(v.abs()));
                assert!(err < 1e-5 * 20.0, "{n}x{k}x{d}: max abs error {err}");
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    /// The SIMD kernels' exp, one lane in scalar float64 steps (`fnmadd(a, b, c)` is `(-a).mul_add(b, c)`).
    fn exp_as_the_simd_kernels(x: f32) -> f32 {
        let x = x.max(-104.0) as f64;
        let n = (x * std::f64::consts::LOG2_E).round_ties_even();
        let r = (-n).mul_add(LN2_HI, x);
        let r = (-n).mul_add(LN2_LO, r);
        let mut p = EXP_TAYLOR[0];
        for &c in &EXP_TAYLOR[1..] {
            p = p.mul_add(r, c);
        }
        (p * 2f64.powi(n as i32)) as f32
    }

    /// Both SIMD softmax kernels do, per channel, max over the tokens, then `den += e`, `acc = e·v + acc`
    /// (fused) in token order with the exp above, then `acc / den`: the same bits as this scalar loop, so
    /// the AVX2 and AVX-512 paths agree exactly. Each kernel the CPU has is called directly, so an AVX-512
    /// machine checks the AVX2 kernel too.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn simd_softmax_is_the_sequential_fused_sum_exactly() {
        let avx512 = is_x86_feature_detected!("avx512f");
        let avx2 = is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma");
        for (name, present) in [("AVX-512", avx512), ("AVX2+FMA", avx2)] {
            if present {
                softmax_kernel_is_the_sequential_fused_sum_exactly(name);
            } else {
                println!("skipped the exact {name} softmax test: this CPU lacks it");
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    fn softmax_kernel_is_the_sequential_fused_sum_exactly(name: &str) {
        let (n, k, d) = (6, 9, 21);
        let mut seed = 4u64;
        let mut next = || {
            seed = nsdp_geom::splitmix64(seed);
            ((seed >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 60.0
        };
        let logits = Array2::from_shape_fn((n * k, d), |_| next());
        let values = Array2::from_shape_fn((n * k, d), |_| next());
        let (el, ev): (Vec<f32>, Vec<f32>) = (0..d).map(|_| (next(), next())).unzip();
        for extra in [None, Some((el.as_slice(), ev.as_slice()))] {
            let mut out = Array2::zeros((n, d));
            // SAFETY: the caller detected the kernel's features; shapes and layouts are the kernels' contract.
            unsafe {
                match name {
                    "AVX-512" => avx512::softmax_weighted_sum(logits.view(), values.view(), k, extra, out.view_mut()),
                    _ => avx2::softmax_weighted_sum(logits.view(), values.view(), k, extra, out.view_mut()),
                }
            }
            for i in 0..n {
                for c in 0..d {
                    let mut tokens: Vec<(f32, f32)> =
                        (i * k..(i + 1) * k).map(|j| (logits[[j, c]], values[[j, c]])).collect();
                    let m0 = extra.map_or(tokens[0].0, |(l, _)| l[c]);
                    let m = tokens.iter().fold(m0, |m, t| m.max(t.0));
                    tokens.extend(extra.map(|(l, v)| (l[c], v[c])));
                    let (den, acc) = tokens.iter().fold((0.0f32, 0.0f32), |(den, acc), &(l, v)| {
                        let e = exp_as_the_simd_kernels(l - m);
                        (den + e, e.mul_add(v, acc))
                    });
                    assert_eq!(out[[i, c]].to_bits(), (acc / den).to_bits(), "{name}: centre {i}, channel {c}");
                }
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn vector_exp_is_the_scalar_steps_exactly() {
        use std::arch::x86_64::*;
        let xs = (0..200_000).map(|i| -(i as f32) * 5.3e-4);
        if crate::simd::avx512_detected() {
            for x in xs.clone() {
                let mut out = [0.0f32; 16];
                // SAFETY: AVX-512F detected above.
                unsafe { _mm512_storeu_ps(out.as_mut_ptr(), super::avx512::exp(_mm512_set1_ps(x))) };
                assert_eq!(out[0].to_bits(), exp_as_the_simd_kernels(x).to_bits(), "AVX-512 exp({x})");
            }
        }
        if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            for x in xs {
                let mut out = [0.0f32; 8];
                // SAFETY: AVX2 and FMA detected above.
                unsafe { _mm256_storeu_ps(out.as_mut_ptr(), super::avx2::exp(_mm256_set1_ps(x))) };
                assert_eq!(out[0].to_bits(), exp_as_the_simd_kernels(x).to_bits(), "AVX2 exp({x})");
            }
        }
    }

    #[test]
    fn avx512_and_scalar_softmax_agree() {
        vector_and_scalar_paths_agree(crate::simd::Kernels::Avx512);
    }

    #[test]
    fn avx2_and_scalar_softmax_agree() {
        vector_and_scalar_paths_agree(crate::simd::Kernels::Avx2);
    }

    #[test]
    #[should_panic(expected = "must be [2 × 3, 4]")]
    fn too_few_token_rows_panic_in_release_builds_too() {
        let (logits, values) = (Array2::zeros((5, 4)), Array2::zeros((5, 4)));
        softmax_weighted_sum(logits.view(), values.view(), 3, None, Array2::zeros((2, 4)).view_mut(), &mut Vec::new());
    }

    #[test]
    #[should_panic(expected = "extra token must have 4 channels")]
    fn a_short_extra_token_panics_in_release_builds_too() {
        let (logits, values) = (Array2::zeros((2, 4)), Array2::zeros((2, 4)));
        let extra = Some((&[0.0f32; 2][..], &[0.0f32; 4][..]));
        softmax_weighted_sum(logits.view(), values.view(), 1, extra, Array2::zeros((2, 4)).view_mut(), &mut Vec::new());
    }

    #[test]
    #[should_panic(expected = "k ≥ 1")]
    fn zero_tokens_per_centre_panic() {
        let empty = Array2::<f32>::zeros((0, 4));
        softmax_weighted_sum(empty.view(), empty.view(), 0, None, Array2::zeros((2, 4)).view_mut(), &mut Vec::new());
    }

    #[test]
    fn extra_token_joins_the_softmax() {
        let logits = array![[0.0f32]];
        let values = array![[2.0f32]];
        let mut out = Array2::zeros((1, 1));
        softmax_weighted_sum(logits.view(), values.view(), 1, Some((&[0.0], &[4.0])), out.view_mut(), &mut Vec::new());
        assert!((out[[0, 0]] - 3.0).abs() < 1e-6);
    }
}
