//! glTF 2.0 and GLB in and out (SPEC 9).
//!
//! Reading: every triangle primitive (TRIANGLES, TRIANGLE_STRIP, TRIANGLE_FAN; points and lines are skipped) of
//! the default scene (`scene`, else scene 0), nodes depth-first in child order, each primitive's POSITION
//! elements in order, primitive after primitive, node after node; a mesh used by two nodes appears twice. Node
//! transforms (TRS or matrix) are composed in f64 and applied, so the mesh is in world space, except:
//!
//! - a skinned node (one with `skin`): its positions are taken as stored (the bind pose), its node transform
//!   is not applied, as the glTF spec says a skinned mesh ignores the transform of the node that holds it;
//! - a node whose world matrix is singular (scale 0, a common way to hide a node) is invisible: it is left
//!   out, and written back as it was.
//!
//! Morph targets are read as their base positions. Indexed (u8/u16/u32) or not, sparse accessors, interleaved
//! (`byteStride`) buffer views, `data:` URIs, external buffers relative to the file (relative paths only, and
//! only when the caller gives a folder) and the GLB BIN chunk are read; quantized positions
//! (KHR_mesh_quantization) are dequantized. A required extension other than those that only shade
//! (`KHR_materials_*`, texture and light extensions, [`HARMLESS_REQUIRED`]) is an error naming it (Draco,
//! meshopt, GPU instancing, ...); meshopt is an error even when only used, as its fallback holds no data;
//! Draco when only used is read from its uncompressed fallback. Extensions that are only used pass through.
//!
//! The JSON is read twice: as `gltf::json::Root` (structure, validated by the `gltf` crate) and as a
//! `serde_json::Value`, which keeps every extension, extra and unknown key. Writing edits the `Value`, so what
//! nsdp does not know passes through unchanged.

mod animation;
mod container;
mod plain;
mod read;
#[cfg(test)]
mod tests;
mod write;

pub(crate) use animation::write_like_animated;
pub use animation::write_morph_animation;
pub(crate) use plain::write_plain;
pub(crate) use read::{parse, GltfSource};
pub(crate) use write::write_like;
