//! TD-Nets and the two-network model, loaded from an nsdp model file (SPEC section 3).

use std::collections::HashMap;

use ndarray::{ArrayView2, ArrayViewMut2};
use nsdp_geom::Point3;
use rayon::prelude::*;

use crate::config::{Config, Network};
use crate::decoder::{CrossTransformerDecoder, DecoderContext, DecoderScratch};
use crate::encoder::{Encoding, PointTransformerEncoder, Trace};
use crate::scratch::with_scratch;
use crate::store::{LoadError, Params, TensorStore};

/// Queries decoded per parallel work item; fixed so results do not depend on the thread count.
pub const QUERIES_PER_CHUNK: usize = 64;

/// One TD-Net: point-transformer encoder + cross-attention decoder.
pub struct TdNet {
    /// The encoder.
    pub encoder: PointTransformerEncoder,
    /// The decoder.
    pub decoder: CrossTransformerDecoder,
}

/// An encoding ready for decoding: the encoder's output and the decoder's query-independent constants
/// precomputed from it.
pub struct EncodingWithContext {
    /// The encoder's output.
    pub encoding: Encoding,
    context: DecoderContext,
}

impl TdNet {
    /// Loads `network`'s `encoder.*` and `decoder.*` under `p`.
    pub fn load(p: &Params, config: &Config, network: Network) -> Result<Self, LoadError> {
        Ok(TdNet {
            encoder: PointTransformerEncoder::load(&p.pp("encoder"), &config.encoder, network)?,
            decoder: CrossTransformerDecoder::load(&p.pp("decoder"), &config.decoder)?,
        })
    }

    /// Encodes a cloud `[N, 3 | 7]` and precomputes the decoder's per-encoding constants.
    pub fn encode(&self, input: ArrayView2<f32>, trace: Option<&mut Trace>) -> EncodingWithContext {
        let encoding = self.encoder.encode(input, trace);
        let context = self.decoder.context(&encoding);
        EncodingWithContext { encoding, context }
    }

    /// Decodes `queries` against `encoded` in parallel chunks: the predicted positions, `[Q, 3]`.
    pub fn decode(&self, encoded: &EncodingWithContext, queries: &[Point3]) -> Vec<Point3> {
        let mut out = vec![[0.0f32; 3]; queries.len()];
        out.par_chunks_mut(QUERIES_PER_CHUNK).zip(queries.par_chunks(QUERIES_PER_CHUNK)).for_each(|(out, q)| {
            let out = ArrayViewMut2::from_shape((out.len(), 3), out.as_flattened_mut()).expect("[Q, 3]");
            with_scratch(|s: &mut DecoderScratch| self.decoder.decode_chunk(&encoded.context, q, s, out));
        });
        out
    }

    /// The anchors each query attends to (for tests), `[Q × nneigh]`.
    pub fn decoder_neighbours(&self, encoded: &EncodingWithContext, queries: &[Point3]) -> Vec<u32> {
        self.decoder.neighbours(&encoded.context, queries)
    }
}

/// The end-to-end model: `backward` (Ω_b, source → canonical) and `forward` (Ω_f, canonical → target).
pub struct Model {
    /// Ω_b, the release's `model_canonicalize`.
    pub backward: TdNet,
    /// Ω_f, the release's `model_deform`.
    pub forward: TdNet,
    /// The configuration both networks share.
    pub config: Config,
    /// The file's `__metadata__`.
    pub metadata: HashMap<String, String>,
    /// Number of stored scalars.
    pub parameters: usize,
}

impl Model {
    /// Loads a model file. Every missing, misshapen or unused tensor and every bad metadata value is an error
    /// naming it.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, LoadError> {
        let store = TensorStore::from_bytes(bytes)?;
        let metadata = store.metadata().clone();
        let meta = |key: &str| metadata.get(key).ok_or_else(|| LoadError::Metadata(format!("missing `{key}`")));
        if meta("nsdp.format")? != "1" {
            return Err(LoadError::Metadata(format!("nsdp.format is `{}`, this nsdp reads `1`", meta("nsdp.format")?)));
        }
        if let Some(output) = metadata.get("nsdp.output") {
            if output != "position" {
                return Err(LoadError::Metadata(format!("nsdp.output is `{output}`, nsdp needs `position`")));
            }
        }
        let config = Config::from_json(meta("nsdp.config")?).map_err(LoadError::Metadata)?;
        let root = store.root();
        let load = |network: Network| TdNet::load(&root.pp(network.tensor_prefix()), &config, network);
        let (backward, forward) = (load(Network::Backward)?, load(Network::Forward)?);
        store.check_all_used()?;
        Ok(Model { backward, forward, config, parameters: store.parameter_count(), metadata })
    }
}

/// A complete model file (SPEC section 3) for `config` holding portable random weights of `seed`
/// ([`crate::portable`]), identical to what `tools/nsdp_ref/portable_init.py` builds. For tests and benchmarks.
pub fn portable_model_file(config: &Config, seed: u64) -> Vec<u8> {
    let store = TensorStore::portable(seed);
    let root = store.root();
    for network in [Network::Backward, Network::Forward] {
        TdNet::load(&root.pp(network.tensor_prefix()), config, network).expect("portable store invents every tensor");
    }
    let metadata: HashMap<String, String> = [
        ("nsdp.format", "1".to_string()),
        ("nsdp.config", config.to_json()),
        ("nsdp.output", "position".to_string()),
        ("nsdp.space", "centroid+pca0.35,z-up,head-y".to_string()),
        ("nsdp.trained_on", format!("random (portable_init, seed {seed})")),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    let tensors = store.tensors();
    let bytes: Vec<Vec<u8>> =
        tensors.iter().map(|(_, _, d)| d.iter().flat_map(|v| v.to_le_bytes()).collect()).collect();
    let views = tensors.iter().zip(&bytes).map(|((name, shape, _), b)| {
        (name.clone(), safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.clone(), b).expect("sized"))
    });
    safetensors::tensor::serialize(views, Some(metadata)).expect("serialise model")
}
