//! `PointTransformerEncoder` (SPEC section 2): a cloud to anchored local codes plus a global code.

use std::collections::BTreeMap;

use ndarray::{Array1, Array2, ArrayView2, Axis};
use nsdp_geom::{farthest_point_sampling, knn, Point3};

use crate::attention::{Neighbours, TransformerBlock, TransformerSetAbstraction};
use crate::config::{EncoderConfig, Network};
use crate::linear::{Affine, Linear, Mlp2};
use crate::scratch::{par_row_chunks, with_scratch, Buf};
use crate::store::{LoadError, Params};

/// What an encoder produces: anchors `c`, their local codes `z` and the global code `z_glo`
/// ([`crate::EncodingWithContext`] adds the decoder's constants computed from it).
#[derive(Debug, Clone)]
pub struct Encoding {
    /// Anchor positions, `[A]`.
    pub anchors: Vec<Point3>,
    /// Local codes, `[A, d_transformer]`.
    pub local: Array2<f32>,
    /// Global code, `[d_transformer]`.
    pub global: Array1<f32>,
}

/// Intermediate results of one encoding, by the golden files' names (`stage.*`, `fps.*`, `knn.*`).
#[derive(Debug, Default)]
pub struct Trace {
    /// Features after each stage, e.g. `transformer_begin`, `transition_downs.0`, `fc1`.
    pub stages: BTreeMap<String, Array2<f32>>,
    /// Index sets, e.g. `fps.0` (`[npoint]`, 1 column) or `knn.transformer_downs.1` (`[n, k]`).
    pub indices: BTreeMap<String, (Vec<u32>, usize)>,
}

impl Trace {
    fn stage(trace: &mut Option<&mut Trace>, name: impl Into<String>, f: &Array2<f32>) {
        if let Some(t) = trace {
            t.stages.insert(name.into(), f.clone());
        }
    }

    fn indices(trace: &mut Option<&mut Trace>, name: impl Into<String>, idx: &[u32], cols: usize) {
        if let Some(t) = trace {
            t.indices.insert(name.into(), (idx.to_vec(), cols));
        }
    }
}

/// `ElementwiseMLP(x) = bn3(x + relu(bn2(conv2(relu(bn1(conv1(x)))))))`, BatchNorms 1 and 2 folded.
pub struct ElementwiseMlp {
    conv1_bn1: Linear,
    conv2_bn2: Linear,
    bn3: Affine,
}

impl ElementwiseMlp {
    /// Loads an `ElementwiseMLP` of width `dim`.
    pub fn load(p: &Params, dim: usize) -> Result<Self, LoadError> {
        let bn = |name: &str| Affine::load_batchnorm(&p.pp(name), dim);
        Ok(ElementwiseMlp {
            conv1_bn1: Linear::load(&p.pp("conv1"), dim, dim, true)?.then_affine(&bn("bn1")?),
            conv2_bn2: Linear::load(&p.pp("conv2"), dim, dim, true)?.then_affine(&bn("bn2")?),
            bn3: bn("bn3")?,
        })
    }

    /// Applies the block to every row of `x`.
    pub fn forward(&self, x: ArrayView2<f32>) -> Array2<f32> {
        let dim = x.ncols();
        let mut out = Array2::zeros(x.raw_dim());
        par_row_chunks(&mut out, 1, |first, mut out| {
            with_scratch(|(h1, h2): &mut (Buf, Buf)| {
                let rows = out.nrows();
                let xs = x.slice(ndarray::s![first..first + rows, ..]);
                let mut a = h1.matrix(rows, dim);
                self.conv1_bn1.forward_relu_into(xs, a.view_mut());
                let mut b = h2.matrix(rows, dim);
                self.conv2_bn2.forward_relu_into(a.view(), b.view_mut());
                out.assign(&xs);
                out += &b;
                self.bn3.apply_inplace(out);
            })
        });
        out
    }
}

struct Stage {
    transition_down: TransformerSetAbstraction,
    elementwise_extra: ElementwiseMlp,
    transformer_down: TransformerBlock,
    elementwise: ElementwiseMlp,
}

/// The point-transformer encoder of one TD-Net.
pub struct PointTransformerEncoder {
    /// `enc_sdf`: the forward network's 4 handle channels (target·mask, mask) to features.
    enc_sdf: Option<Linear>,
    transformer_begin: TransformerBlock,
    stages: Vec<Stage>,
    fc1: Option<Linear>,
    finals: Vec<(TransformerBlock, ElementwiseMlp)>,
    fc_middle: Mlp2,
    config: EncoderConfig,
}

impl PointTransformerEncoder {
    /// Loads `encoder` of `network` (its input and first block differ, see [`Network`]).
    pub fn load(p: &Params, config: &EncoderConfig, network: Network) -> Result<Self, LoadError> {
        let forward = network == Network::Forward;
        let (dr, dt) = (config.d_reduced, config.d_transformer);
        let width = |t: usize| if t == 0 { dr } else { dt };
        let mut stages = Vec::new();
        for t in 0..config.npoints_per_layer.len() - 1 {
            // Stage 0 runs at d_reduced; fc1 (if any) widens to d_transformer before `elementwise.0`.
            let d = width(t);
            let d_after = if t == 0 { dt } else { d };
            stages.push(Stage {
                transition_down: TransformerSetAbstraction::load(&p.pp("transition_downs").pp(t).pp("sa"), d)?,
                elementwise_extra: ElementwiseMlp::load(&p.pp("elementwise_extras").pp(t), d)?,
                transformer_down: TransformerBlock::load(&p.pp("transformer_downs").pp(t), d, false)?,
                elementwise: ElementwiseMlp::load(&p.pp("elementwise").pp(t), d_after)?,
            });
        }
        let finals = (0..config.nfinal_transformers)
            .map(|i| {
                Ok((
                    TransformerBlock::load(&p.pp("final_transformers").pp(i), dt, false)?,
                    ElementwiseMlp::load(&p.pp("final_elementwise").pp(i), dt)?,
                ))
            })
            .collect::<Result<Vec<_>, LoadError>>()?;
        Ok(PointTransformerEncoder {
            enc_sdf: if forward { Some(Linear::load(&p.pp("enc_sdf"), 4, dr, true)?) } else { None },
            transformer_begin: TransformerBlock::load(&p.pp("transformer_begin"), dr, !forward)?,
            stages,
            fc1: if dr != dt { Some(Linear::load(&p.pp("fc1"), dr, dt, true)?) } else { None },
            finals,
            fc_middle: Mlp2::load(&p.pp("fc_middle"), dt, dt, dt)?,
            config: config.clone(),
        })
    }

    /// Input channels per point: 3 (xyz) for the backward network, 7 (xyz, target·mask, mask) for the forward.
    pub fn input_channels(&self) -> usize {
        if self.enc_sdf.is_some() {
            7
        } else {
            3
        }
    }

    /// Encodes a cloud `[N, 3 | 7]`; records every stage in `trace` when given.
    /// The caller guarantees `N >= config.min_cloud_points()` and the channel count.
    pub fn encode(&self, input: ArrayView2<f32>, mut trace: Option<&mut Trace>) -> Encoding {
        let cfg = &self.config;
        let mut x: Vec<Point3> = input.rows().into_iter().map(|r| [r[0], r[1], r[2]]).collect();

        let begin_nb = self.self_neighbours(&x, cfg.nneighbor_reduced, false);
        Trace::indices(&mut trace, "knn.transformer_begin", &begin_nb.idx, begin_nb.k);
        let mut f = match &self.enc_sdf {
            Some(enc_sdf) => {
                let sdf = enc_sdf.forward(input.slice(ndarray::s![.., 3..7]));
                self.transformer_begin.forward(&x, Some(sdf.view()), &begin_nb)
            }
            None => self.transformer_begin.forward(&x, None, &begin_nb),
        };
        Trace::stage(&mut trace, "transformer_begin", &f);

        for (t, stage) in self.stages.iter().enumerate() {
            let npoint = cfg.npoints_per_layer[t + 1];
            let centres = farthest_point_sampling(&x, npoint);
            Trace::indices(&mut trace, format!("fps.{t}"), &centres, 1);
            let k = cfg.nneighbor.min(x.len());
            let centre_points: Vec<Point3> = centres.iter().map(|&c| x[c as usize]).collect();
            let nb = Neighbours { idx: knn(&x, &centre_points, k), k };
            Trace::indices(&mut trace, format!("knn.transition_downs.{t}"), &nb.idx, k);
            f = stage.transition_down.forward(&x, f.view(), &centres, &nb);
            x = centre_points;
            Trace::stage(&mut trace, format!("transition_downs.{t}"), &f);

            f = stage.elementwise_extra.forward(f.view());
            Trace::stage(&mut trace, format!("elementwise_extras.{t}"), &f);

            let nb = self.self_neighbours(&x, cfg.nneighbor.min(x.len()), false);
            Trace::indices(&mut trace, format!("knn.transformer_downs.{t}"), &nb.idx, nb.k);
            f = stage.transformer_down.forward(&x, Some(f.view()), &nb);
            Trace::stage(&mut trace, format!("transformer_downs.{t}"), &f);

            if let (0, Some(fc1)) = (t, &self.fc1) {
                f = fc1.forward(f.view());
                Trace::stage(&mut trace, "fc1", &f);
            }
            f = stage.elementwise.forward(f.view());
            Trace::stage(&mut trace, format!("elementwise.{t}"), &f);
        }

        for (i, (transformer, elementwise)) in self.finals.iter().enumerate() {
            let nb = self.self_neighbours(&x, (2 * cfg.nneighbor).min(x.len()), cfg.full_sa);
            if !cfg.full_sa {
                Trace::indices(&mut trace, format!("knn.final_transformers.{i}"), &nb.idx, nb.k);
            }
            f = transformer.forward(&x, Some(f.view()), &nb);
            Trace::stage(&mut trace, format!("final_transformers.{i}"), &f);
            f = elementwise.forward(f.view());
            Trace::stage(&mut trace, format!("final_elementwise.{i}"), &f);
        }

        let pooled = f.fold_axis(Axis(0), f32::NEG_INFINITY, |&m, &v| m.max(v));
        let global = self.fc_middle.forward(pooled.view().insert_axis(Axis(0))).row(0).to_owned();
        Encoding { anchors: x, local: f, global }
    }

    fn self_neighbours(&self, x: &[Point3], k: usize, group_all: bool) -> Neighbours {
        if group_all {
            Neighbours::all(x.len(), x.len())
        } else {
            Neighbours { idx: knn(x, x, k), k }
        }
    }
}
