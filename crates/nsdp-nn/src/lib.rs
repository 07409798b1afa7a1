//! TD-Net inference for nsdp: the layers of SPEC section 2, loaded by the release's tensor names from an
//! nsdp model file (SPEC section 3). Knows nothing of files on disk beyond safetensors bytes.

pub mod attention;
pub mod config;
pub mod decoder;
pub mod encoder;
pub mod gemm;
pub mod linear;
pub mod model;
pub mod ops;
pub mod portable;
mod scratch;
pub mod simd;
pub mod store;

pub use config::{Config, DecoderConfig, EncoderConfig};
pub use encoder::{Encoding, Trace};
pub use model::{portable_model_file, Encoded, Model, TdNet};
pub use store::LoadError;
