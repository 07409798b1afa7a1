//! Network configuration, as stored in the model file's `nsdp.config` (SPEC section 3).

use serde::{Deserialize, Serialize};

/// Which of the two TD-Nets of SPEC section 2 a module belongs to; they differ in their input and first block.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Network {
    /// Ω_b, source → canonical (the release's `model_canonicalize`): xyz input, a position-only first block.
    Backward,
    /// Ω_f, canonical → target (the release's `model_deform`): xyz plus the 4 handle channels (target·mask,
    /// mask), encoded by `enc_sdf`.
    Forward,
}

impl Network {
    /// The network's tensor-name prefix in a model file (SPEC section 3).
    pub fn tensor_prefix(self) -> &'static str {
        match self {
            Network::Backward => "model_canonicalize",
            Network::Forward => "model_deform",
        }
    }
}

/// Encoder hyper-parameters (`model.encoder_kwargs` of the release).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderConfig {
    /// Nominal input size, then the number of points kept by each transition-down stage.
    pub npoints_per_layer: Vec<usize>,
    /// Neighbourhood size of the transition-down and stage transformers.
    pub nneighbor: usize,
    /// Neighbourhood size of the first transformer.
    pub nneighbor_reduced: usize,
    /// Number of final transformer + element-wise pairs.
    pub nfinal_transformers: usize,
    /// Feature width from `fc1` on.
    pub d_transformer: usize,
    /// Feature width of the first stage.
    pub d_reduced: usize,
    /// Final transformers attend over all points (`group_all`) instead of `2 * nneighbor` neighbours.
    #[serde(rename = "full_SA")]
    pub full_sa: bool,
}

/// Decoder hyper-parameters (`model.decoder_kwargs` of the release).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DecoderConfig {
    /// Width of the codes the decoder reads (the encoder's `d_transformer`).
    pub dim_inp: usize,
    /// Attention width.
    pub dim: usize,
    /// Anchors attended by each query.
    pub nneigh: usize,
    /// Width of the Res-FC trunk.
    pub hidden_dim: usize,
    /// Number of Res-FC blocks.
    pub n_blocks: usize,
    /// Output width (3: a position).
    pub out_dim: usize,
}

/// Configuration of one TD-Net (both networks of a model share it).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Encoder hyper-parameters.
    pub encoder: EncoderConfig,
    /// Decoder hyper-parameters.
    pub decoder: DecoderConfig,
}

impl Config {
    /// The configuration of the checkpoint released with the paper.
    pub fn released() -> Self {
        Config {
            encoder: EncoderConfig {
                npoints_per_layer: vec![5000, 500, 100],
                nneighbor: 16,
                nneighbor_reduced: 10,
                nfinal_transformers: 3,
                d_transformer: 256,
                d_reduced: 120,
                full_sa: true,
            },
            decoder: DecoderConfig { dim_inp: 256, dim: 200, nneigh: 7, hidden_dim: 128, n_blocks: 5, out_dim: 3 },
        }
    }

    /// Parses `nsdp.config` JSON and checks that it describes a network this crate can run.
    pub fn from_json(text: &str) -> Result<Self, String> {
        let config: Config = serde_json::from_str(text).map_err(|e| format!("nsdp.config: {e}"))?;
        config.validate()?;
        Ok(config)
    }

    /// The `nsdp.config` JSON of this configuration.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("config serialises")
    }

    /// Width of the features leaving transition stage `t` (SPEC 2: `d_reduced` until `fc1`).
    pub fn stage_width(&self, t: usize) -> usize {
        if t == 0 {
            self.encoder.d_reduced
        } else {
            self.encoder.d_transformer
        }
    }

    /// Number of anchors an encoding holds: the last stage's point count.
    pub fn anchors(&self) -> usize {
        *self.encoder.npoints_per_layer.last().expect("validated: non-empty")
    }

    /// Smallest encoder cloud the network accepts.
    pub fn min_cloud_points(&self) -> usize {
        let e = &self.encoder;
        e.npoints_per_layer[1..].iter().copied().max().unwrap_or(0).max(e.nneighbor_reduced)
    }

    fn validate(&self) -> Result<(), String> {
        let e = &self.encoder;
        let d = &self.decoder;
        let bad = |what: &str| Err(format!("nsdp.config: {what}"));
        if e.npoints_per_layer.len() < 2 {
            return bad("encoder.npoints_per_layer needs at least two entries (input size, then one stage)");
        }
        if e.npoints_per_layer.contains(&0) {
            return bad("encoder.npoints_per_layer entries must be positive");
        }
        if e.nneighbor == 0 || e.nneighbor_reduced == 0 || e.d_transformer == 0 || e.d_reduced == 0 {
            return bad("encoder sizes must be positive");
        }
        if d.dim_inp != e.d_transformer {
            return bad(&format!(
                "decoder.dim_inp ({}) must equal encoder.d_transformer ({})",
                d.dim_inp, e.d_transformer
            ));
        }
        if d.dim == 0 || d.hidden_dim == 0 || d.nneigh == 0 {
            return bad("decoder sizes must be positive");
        }
        if d.out_dim != 3 {
            return bad(&format!("decoder.out_dim is {}, nsdp predicts positions (3)", d.out_dim));
        }
        if d.nneigh > self.anchors() {
            return bad(&format!("decoder.nneigh ({}) exceeds the number of anchors ({})", d.nneigh, self.anchors()));
        }
        Ok(())
    }
}
