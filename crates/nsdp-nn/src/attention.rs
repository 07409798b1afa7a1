//! Vector self-attention blocks of the encoder: PTB (`TransformerBlock`) and PAB
//! (`TransformerSetAbstraction`), SPEC section 2.

use ndarray::{Array2, ArrayView2, ArrayViewMut2, Axis};
use nsdp_geom::Point3;

use crate::linear::{Affine, Linear, Mlp2};
use crate::ops::{gather_add, gather_query_minus_key, softmax_weighted_sum};
use crate::scratch::{par_row_chunks, with_scratch, Buf};
use crate::store::{LoadError, Params};

/// Neighbour lists: row `i` holds the `k` token indices of centre `i`.
pub struct Neighbours {
    /// Row-major `[centres × k]` indices.
    pub idx: Vec<u32>,
    /// Tokens per centre.
    pub k: usize,
}

impl Neighbours {
    /// Every point is a neighbour of every centre (`group_all`).
    pub fn all(centres: usize, points: usize) -> Self {
        Neighbours { idx: (0..centres).flat_map(|_| 0..points as u32).collect(), k: points }
    }
}

#[derive(Default)]
struct AttnScratch {
    rel: Buf,
    hidden: Buf,
    delta: Buf,
    tokens: Buf,
    logits: Buf,
    work: Vec<f32>,
    conv: Buf,
    conv_hidden: Buf,
    query: Buf,
    second: Buf,
}

/// `rel[r] = a(i) - b(j)` for token row `r` of centre `i = first + r / k`, `j = idx[first * k + r]`.
fn relative_positions(
    mut rel: ArrayViewMut2<f32>,
    first: usize,
    nb: &Neighbours,
    centre: impl Fn(usize) -> Point3,
    neighbour_minus_centre: bool,
    points: &[Point3],
) {
    for (r, mut row) in rel.rows_mut().into_iter().enumerate() {
        let c = centre(first + r / nb.k);
        let p = points[nb.idx[first * nb.k + r] as usize];
        for a in 0..3 {
            row[a] = if neighbour_minus_centre { p[a] - c[a] } else { c[a] - p[a] };
        }
    }
}

/// The neighbour indices of centres `first ..` covering `rows` token rows.
fn token_indices(nb: &Neighbours, first: usize, rows: usize) -> &[u32] {
    &nb.idx[first * nb.k..first * nb.k + rows]
}

/// Contiguous data of a standard-layout matrix view.
fn flat<'a>(m: &'a ArrayView2<f32>) -> &'a [f32] {
    m.as_slice().expect("standard layout")
}

/// `TransformerBlock(d, k, pos_only, group_all)`: point-transformer vector self-attention (PTB).
pub struct TransformerBlock {
    fc_delta: Mlp2,
    fc_gamma: Mlp2,
    /// `(w_qs, w_ks, w_vs)`; absent for the pos-only block, which has no features to attend with.
    qkv: Option<(Linear, Linear, Linear)>,
    bn: Affine,
    dim: usize,
}

impl TransformerBlock {
    /// Loads the block `p` of width `dim`. A pos-only block still owns (unused) `w_qs/w_ks/w_vs` tensors.
    pub fn load(p: &Params, dim: usize, pos_only: bool) -> Result<Self, LoadError> {
        let w = |name: &str| Linear::load(&p.pp(name), dim, dim, false);
        let (q, k, v) = (w("w_qs")?, w("w_ks")?, w("w_vs")?);
        Ok(TransformerBlock {
            fc_delta: Mlp2::load(&p.pp("fc_delta"), 3, dim, dim)?,
            fc_gamma: Mlp2::load(&p.pp("fc_gamma"), dim, dim, dim)?,
            qkv: if pos_only { None } else { Some((q, k, v)) },
            bn: Affine::load_batchnorm(&p.pp("bn"), dim)?,
            dim,
        })
    }

    /// PTB on points `x` with features `f` (`None` for the pos-only block) and neighbour lists `nb`:
    /// `out_i = bn(f_i + Σ_j softmax_j(fc_gamma(q_i − k_j + δ_ij)) ⊙ (v_j + δ_ij))`, `δ_ij = fc_delta(x_i − x_j)`.
    pub fn forward(&self, x: &[Point3], f: Option<ArrayView2<f32>>, nb: &Neighbours) -> Array2<f32> {
        let projections = match (&self.qkv, f) {
            (Some((wq, wk, wv)), Some(f)) => Some((wq.forward(f), wk.forward(f), wv.forward(f))),
            _ => None,
        };
        let (d, k) = (self.dim, nb.k);
        let mut out = Array2::zeros((x.len(), d));
        par_row_chunks(&mut out, k, |first, mut out| {
            with_scratch(|s: &mut AttnScratch| {
                let rows = out.nrows() * k;
                let mut rel = s.rel.matrix(rows, 3);
                relative_positions(rel.view_mut(), first, nb, |i| x[i], false, x);
                let mut delta = s.delta.matrix(rows, d);
                self.fc_delta.forward_into(rel.view(), s.hidden.matrix(rows, d), delta.view_mut());
                let mut tokens = s.tokens.matrix(rows, d);
                let mut logits = s.logits.matrix(rows, d);
                match &projections {
                    Some((q, kf, v)) => {
                        let idx = token_indices(nb, first, rows);
                        let q = q.slice(ndarray::s![first..first + out.nrows(), ..]);
                        let dl = delta.as_slice().expect("scratch");
                        gather_query_minus_key(
                            tokens.as_slice_mut().expect("scratch"),
                            idx,
                            k,
                            flat(&q),
                            flat(&kf.view()),
                            dl,
                            d,
                        );
                        self.fc_gamma.forward_into(tokens.view(), s.hidden.matrix(rows, d), logits.view_mut());
                        gather_add(tokens.as_slice_mut().expect("scratch"), idx, flat(&v.view()), dl, d);
                        softmax_weighted_sum(logits.view(), tokens.view(), k, None, out.view_mut(), &mut s.work);
                        out +=
                            &f.expect("features with projections").slice(ndarray::s![first..first + out.nrows(), ..]);
                    }
                    None => {
                        self.fc_gamma.forward_into(delta.view(), s.hidden.matrix(rows, d), logits.view_mut());
                        softmax_weighted_sum(logits.view(), delta.view(), k, None, out.view_mut(), &mut s.work);
                    }
                }
                self.bn.apply_inplace(out);
            })
        });
        out
    }
}

/// `TransformerSetAbstraction` (PAB, `transition_downs.t.sa`): FPS-selected centres attend twice to their
/// neighbourhoods in the full set.
pub struct TransformerSetAbstraction {
    fc_delta1: Mlp2,
    fc_gamma1: Mlp2,
    fc_gamma2: Mlp2,
    w_qs: Linear,
    w_ks: Linear,
    w_vs: Linear,
    w_qs2: Linear,
    w_ks2: Linear,
    w_vs2: Linear,
    /// `conv1` with `bn1` folded in, then `conv2`.
    conv1_bn1: Linear,
    conv2: Linear,
    bnorm0: Affine,
    bnorm1: Affine,
    bnorm2: Affine,
    dim: usize,
}

impl TransformerSetAbstraction {
    /// Loads `transition_downs.t.sa` of width `dim`.
    pub fn load(p: &Params, dim: usize) -> Result<Self, LoadError> {
        let w = |name: &str| Linear::load(&p.pp(name), dim, dim, false);
        let bn = |name: &str| Affine::load_batchnorm(&p.pp(name), dim);
        Ok(TransformerSetAbstraction {
            fc_delta1: Mlp2::load(&p.pp("fc_delta1"), 3, dim, dim)?,
            fc_gamma1: Mlp2::load(&p.pp("fc_gamma1"), dim, dim, dim)?,
            fc_gamma2: Mlp2::load(&p.pp("fc_gamma2"), dim, dim, dim)?,
            w_qs: w("w_qs")?,
            w_ks: w("w_ks")?,
            w_vs: w("w_vs")?,
            w_qs2: w("w_qs2")?,
            w_ks2: w("w_ks2")?,
            w_vs2: w("w_vs2")?,
            conv1_bn1: Linear::load(&p.pp("conv1"), dim, dim, true)?.then_affine(&bn("bn1")?),
            conv2: Linear::load(&p.pp("conv2"), dim, dim, true)?,
            bnorm0: bn("bnorm0")?,
            bnorm1: bn("bnorm1")?,
            bnorm2: bn("bnorm2")?,
            dim,
        })
    }

    /// PAB on `(x, f)` with FPS centres `centres` and their neighbours `nb` in `x`; returns the centres'
    /// new features (their positions are `x[centres]`).
    pub fn forward(&self, x: &[Point3], f: ArrayView2<f32>, centres: &[u32], nb: &Neighbours) -> Array2<f32> {
        let (d, k) = (self.dim, nb.k);
        let fc = f.select(Axis(0), &centres.iter().map(|&c| c as usize).collect::<Vec<_>>());
        let q1 = self.w_qs.forward(fc.view());
        let (k1, v1) = (self.w_ks.forward(f), self.w_vs.forward(f));
        let (k2, v2) = (self.w_ks2.forward(f), self.w_vs2.forward(f));
        let mut out = Array2::zeros((centres.len(), d));
        par_row_chunks(&mut out, k, |first, mut out| {
            with_scratch(|s: &mut AttnScratch| {
                let m = out.nrows();
                let rows = m * k;
                let mut rel = s.rel.matrix(rows, 3);
                relative_positions(rel.view_mut(), first, nb, |i| x[centres[i] as usize], true, x);
                let mut delta = s.delta.matrix(rows, d);
                self.fc_delta1.forward_into(rel.view(), s.hidden.matrix(rows, d), delta.view_mut());
                let mut tokens = s.tokens.matrix(rows, d);
                let mut logits = s.logits.matrix(rows, d);

                // First attention: r1 = Σ softmax(fc_gamma1(q − k + δ)) ⊙ (v + δ).
                let idx = token_indices(nb, first, rows);
                let q = q1.slice(ndarray::s![first..first + m, ..]);
                let dl = delta.as_slice().expect("scratch");
                gather_query_minus_key(
                    tokens.as_slice_mut().expect("scratch"),
                    idx,
                    k,
                    flat(&q),
                    flat(&k1.view()),
                    dl,
                    d,
                );
                self.fc_gamma1.forward_into(tokens.view(), s.hidden.matrix(rows, d), logits.view_mut());
                gather_add(tokens.as_slice_mut().expect("scratch"), idx, flat(&v1.view()), dl, d);
                let mut r1 = s.conv.matrix(m, d);
                softmax_weighted_sum(logits.view(), tokens.view(), k, None, r1.view_mut(), &mut s.work);

                // r1 = bnorm0(r1 + conv2(relu(bn1(conv1(r1))))).
                let mut h = s.conv_hidden.matrix(m, d);
                self.conv1_bn1.forward_relu_into(r1.view(), h.view_mut());
                let mut t = s.second.matrix(m, d);
                self.conv2.forward_into(h.view(), t.view_mut());
                r1 += &t;
                self.bnorm0.apply_inplace(r1.view_mut());

                // Second attention, queried by r1: r2 = Σ softmax(fc_gamma2(q2 − k2 + δ)) ⊙ (v2 + δ).
                let mut q2 = s.query.matrix(m, d);
                self.w_qs2.forward_into(r1.view(), q2.view_mut());
                gather_query_minus_key(
                    tokens.as_slice_mut().expect("scratch"),
                    idx,
                    k,
                    flat(&q2.view()),
                    flat(&k2.view()),
                    dl,
                    d,
                );
                self.fc_gamma2.forward_into(tokens.view(), s.hidden.matrix(rows, d), logits.view_mut());
                gather_add(tokens.as_slice_mut().expect("scratch"), idx, flat(&v2.view()), dl, d);
                softmax_weighted_sum(logits.view(), tokens.view(), k, None, out.view_mut(), &mut s.work);

                // out = bnorm2(bnorm1(r1 + r2) + f_c).
                out += &r1;
                self.bnorm1.apply_inplace(out.view_mut());
                out += &fc.slice(ndarray::s![first..first + m, ..]);
                self.bnorm2.apply_inplace(out);
            })
        });
        out
    }
}
