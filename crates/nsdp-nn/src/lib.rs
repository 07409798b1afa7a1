//! TD-Net inference for nsdp: the layers of SPEC section 2, loaded by the release's tensor names from an
//! nsdp model file (SPEC section 3). Knows nothing of files on disk beyond safetensors bytes.

pub mod attention;
pub mod config;
pub mod decoder;
pub mod encoder;
mod gemm;
pub mod linear;
pub mod model;
mod ops;
pub mod portable;
mod scratch;
mod simd;
pub mod store;

pub use config::{Config, DecoderConfig, EncoderConfig, Network};
pub use encoder::{Encoding, Trace};
/// The matrix product every layer runs on, public for `examples/gemm_rate.rs` and benchmarks only.
pub use gemm::PackedLinear;
pub use model::{portable_model_file, EncodingWithContext, Model, TdNet};
/// Which kernels run on this CPU (and `NSDP_PORTABLE`), for benchmark and diagnostic output.
pub use simd::{kernels, Kernels};
pub use store::LoadError;
