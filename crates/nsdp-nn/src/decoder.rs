//! `CrossTransformerDecoder` (SPEC section 2): a query point attends to its nearest anchors and the global
//! token, then a Res-FC trunk maps the result to a position.

use ndarray::{Array1, Array2, ArrayView2, ArrayViewMut2};
use nsdp_geom::{knn, Point3};

use crate::config::DecoderConfig;
use crate::encoder::Encoding;
use crate::linear::{Linear, Mlp2};
use crate::ops::{gather_add, relu_inplace, softmax_weighted_sum};
use crate::scratch::Buf;
use crate::store::{LoadError, Params};

/// `CrossTransformerBlock(dim_inp, dim, nneigh)` (`decoder.ct1`).
pub struct CrossTransformerBlock {
    fc_delta: Mlp2,
    fc_gamma: Mlp2,
    w_qs: Linear,
    w_ks: Linear,
    w_vs: Linear,
    w_k_global: Linear,
    w_v_global: Linear,
}

/// `ResnetBlockFC(x) = x + fc_1(relu(fc_0(relu(x))))`.
pub struct ResnetBlockFc {
    fc_0: Linear,
    fc_1: Linear,
}

/// The decoder of one TD-Net.
pub struct CrossTransformerDecoder {
    ct1: CrossTransformerBlock,
    /// `init_enc` and every `fc_c[i]` stacked: all read `h`, so they are one matrix product.
    init_and_fc_c: Linear,
    blocks: Vec<ResnetBlockFc>,
    fc_out: Linear,
    config: DecoderConfig,
}

/// Everything about an encoding that the decoder needs and that does not depend on the query: the anchors,
/// `query − k_j` per anchor (the query is `w_qs z_glo`), `v_j`, and the global token's logits and value.
pub struct DecoderContext {
    anchors: Vec<Point3>,
    query_minus_key: Array2<f32>,
    values: Array2<f32>,
    global_logits: Vec<f32>,
    global_value: Vec<f32>,
}

/// Per-thread buffers of the decoder, reused across chunks of queries.
#[derive(Default)]
pub struct DecoderScratch {
    rel: Buf,
    hidden: Buf,
    delta: Buf,
    tokens: Buf,
    logits: Buf,
    h: Buf,
    conds: Buf,
    net: Buf,
    block: Buf,
    work: Vec<f32>,
}

impl CrossTransformerDecoder {
    /// Loads `decoder` for `config`.
    pub fn load(p: &Params, config: &DecoderConfig) -> Result<Self, LoadError> {
        let (di, d, hd) = (config.dim_inp, config.dim, config.hidden_dim);
        let ct = p.pp("ct1");
        let w = |name: &str| Linear::load(&ct.pp(name), di, d, false);
        let ct1 = CrossTransformerBlock {
            fc_delta: Mlp2::load(&ct.pp("fc_delta"), 3, d, d)?,
            fc_gamma: Mlp2::load(&ct.pp("fc_gamma"), d, d, d)?,
            w_qs: w("w_qs")?,
            w_ks: w("w_ks")?,
            w_vs: w("w_vs")?,
            w_k_global: w("w_k_global")?,
            w_v_global: w("w_v_global")?,
        };
        let init_enc = Linear::load(&p.pp("init_enc"), d, hd, true)?;
        let fc_c = (0..config.n_blocks)
            .map(|i| Linear::load(&p.pp("fc_c").pp(i), d, hd, true))
            .collect::<Result<Vec<_>, _>>()?;
        let blocks = (0..config.n_blocks)
            .map(|i| {
                let b = p.pp("blocks").pp(i);
                Ok(ResnetBlockFc {
                    fc_0: Linear::load(&b.pp("fc_0"), hd, hd, true)?,
                    fc_1: Linear::load(&b.pp("fc_1"), hd, hd, true)?,
                })
            })
            .collect::<Result<Vec<_>, LoadError>>()?;
        let stacked: Vec<&Linear> = std::iter::once(&init_enc).chain(fc_c.iter()).collect();
        Ok(CrossTransformerDecoder {
            ct1,
            init_and_fc_c: Linear::concat(&stacked),
            blocks,
            fc_out: Linear::load(&p.pp("fc_out"), hd, config.out_dim, true)?,
            config: config.clone(),
        })
    }

    /// Precomputes the query-independent part of decoding against `encoding`.
    pub fn context(&self, encoding: &Encoding) -> DecoderContext {
        let ct = &self.ct1;
        let global = encoding.global.as_slice().expect("contiguous global code");
        let query = Array1::from(ct.w_qs.forward_vec(global));
        let keys = ct.w_ks.forward(encoding.local.view());
        let query_minus_key = Array2::from_shape_fn(keys.raw_dim(), |(j, c)| query[c] - keys[[j, c]]);
        let key_global = ct.w_k_global.forward_vec(global);
        let g: Vec<f32> = query.iter().zip(&key_global).map(|(q, k)| q - k).collect();
        let global_logits =
            ct.fc_gamma.forward(ArrayView2::from_shape((1, g.len()), &g).expect("row")).into_raw_vec_and_offset().0;
        DecoderContext {
            anchors: encoding.anchors.clone(),
            query_minus_key,
            values: ct.w_vs.forward(encoding.local.view()),
            global_logits,
            global_value: ct.w_v_global.forward_vec(global),
        }
    }

    /// Anchors each query attends to, row-major `[queries × nneigh]`.
    pub fn neighbours(&self, ctx: &DecoderContext, queries: &[Point3]) -> Vec<u32> {
        knn(&ctx.anchors, queries, self.config.nneigh)
    }

    /// Decodes a chunk of queries into `out` (`[queries, out_dim]`), single-threaded; the caller splits work
    /// into chunks (see [`crate::TdNet::decode`]).
    pub fn decode_chunk(
        &self,
        ctx: &DecoderContext,
        queries: &[Point3],
        s: &mut DecoderScratch,
        mut out: ArrayViewMut2<f32>,
    ) {
        let ct = &self.ct1;
        let (k, d, hd) = (self.config.nneigh, self.config.dim, self.config.hidden_dim);
        let nq = queries.len();
        let rows = nq * k;
        let idx = self.neighbours(ctx, queries);

        // δ_qj = fc_delta(q − c_j), computed once and used for logits and values.
        let mut rel = s.rel.matrix(rows, 3);
        for (r, mut row) in rel.rows_mut().into_iter().enumerate() {
            let (q, c) = (queries[r / k], ctx.anchors[idx[r] as usize]);
            for a in 0..3 {
                row[a] = q[a] - c[a];
            }
        }
        let mut delta = s.delta.matrix(rows, d);
        ct.fc_delta.forward_into(rel.view(), s.hidden.matrix(rows, d), delta.view_mut());

        // a_j = fc_gamma(query − k_j + δ_qj); values v_j + δ_qj; the global token has δ = 0.
        let mut tokens = s.tokens.matrix(rows, d);
        let dl = delta.as_slice().expect("scratch");
        let qk = ctx.query_minus_key.as_slice().expect("standard layout");
        gather_add(tokens.as_slice_mut().expect("scratch"), &idx, qk, dl, d);
        let mut logits = s.logits.matrix(rows, d);
        ct.fc_gamma.forward_into(tokens.view(), s.hidden.matrix(rows, d), logits.view_mut());
        gather_add(
            tokens.as_slice_mut().expect("scratch"),
            &idx,
            ctx.values.as_slice().expect("standard layout"),
            dl,
            d,
        );
        let mut h = s.h.matrix(nq, d);
        let global = Some((ctx.global_logits.as_slice(), ctx.global_value.as_slice()));
        softmax_weighted_sum(logits.view(), tokens.view(), k, global, h.view_mut(), &mut s.work);

        // net = init_enc(h); net = blocks[i](net + fc_c[i](h)); out = fc_out(relu(net)).
        let mut conds = s.conds.matrix(nq, hd * (self.blocks.len() + 1));
        self.init_and_fc_c.forward_into(h.view(), conds.view_mut());
        let mut net = s.net.matrix(nq, hd);
        net.assign(&conds.slice(ndarray::s![.., 0..hd]));
        for (i, block) in self.blocks.iter().enumerate() {
            net += &conds.slice(ndarray::s![.., (i + 1) * hd..(i + 2) * hd]);
            block.forward_inplace(net.view_mut(), &mut s.block, &mut s.hidden);
        }
        relu_inplace(net.view_mut());
        self.fc_out.forward_into(net.view(), out.view_mut());
    }
}

impl ResnetBlockFc {
    fn forward_inplace(&self, mut x: ArrayViewMut2<f32>, a: &mut Buf, b: &mut Buf) {
        let (n, w) = (x.nrows(), x.ncols());
        let mut t = a.matrix(n, w);
        t.assign(&x);
        relu_inplace(t.view_mut());
        let mut u = b.matrix(n, w);
        self.fc_0.forward_relu_into(t.view(), u.view_mut());
        self.fc_1.forward_into(u.view(), t.view_mut());
        x += &t;
    }
}
