//! The few numeric kernels every layer is built from.

use ndarray::linalg::general_mat_mul;
use ndarray::{ArrayView2, ArrayViewMut2};

/// `c = a b + beta c`, single-threaded (parallelism lives one level up, over row chunks, so results do not
/// depend on the thread count).
pub fn gemm(a: ArrayView2<f32>, b: ArrayView2<f32>, beta: f32, mut c: ArrayViewMut2<f32>) {
    general_mat_mul(1.0, &a, &b, beta, &mut c);
}

/// `x = max(x, 0)`.
pub fn relu_inplace(mut x: ArrayViewMut2<f32>) {
    x.mapv_inplace(|v| v.max(0.0));
}

/// Vector attention's reduction (SPEC 2): for each centre `i` with `k` token rows `i*k .. i*k+k`,
/// `out_i = Σ_j softmax_j(logits_ij) ⊙ values_ij`, softmax over tokens separately per channel.
/// `extra` adds one more token with the same logits and values for every centre (the decoder's global token).
pub fn softmax_weighted_sum(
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

    #[test]
    fn extra_token_joins_the_softmax() {
        let logits = array![[0.0f32]];
        let values = array![[2.0f32]];
        let mut out = Array2::zeros((1, 1));
        softmax_weighted_sum(logits.view(), values.view(), 1, Some((&[0.0], &[4.0])), out.view_mut(), &mut Vec::new());
        assert!((out[[0, 0]] - 3.0).abs() < 1e-6);
    }
}
