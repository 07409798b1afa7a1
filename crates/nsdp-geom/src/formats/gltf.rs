//! glTF 2.0 and GLB in and out. Placeholder: filled in by the glTF work.

use std::path::Path;

use crate::{Mesh, Point3};

/// Everything a glTF held besides the triangle positions, for writing it back.
#[derive(Debug, Clone)]
pub(crate) struct GltfSource;

/// Parses a `.gltf` (JSON) or `.glb` file's bytes; `base` is the directory external buffers are relative to.
pub(crate) fn parse(_bytes: &[u8], _base: Option<&Path>) -> Result<(Mesh, GltfSource), String> {
    Err("glTF is not supported yet".to_string())
}

/// The input glTF with `vertices` (world space, as [`parse`] gave them) as positions, normals recomputed.
pub(crate) fn write_like(
    _source: &GltfSource,
    _rest: &Mesh,
    _vertices: &[Point3],
    _glb: bool,
) -> Result<Vec<u8>, String> {
    Err("glTF is not supported yet".to_string())
}

/// A plain glTF of one mesh: positions, smooth normals, indices.
pub(crate) fn write_plain(_mesh: &Mesh, _glb: bool) -> Vec<u8> {
    Vec::new()
}

/// A GLB of `base` with one morph target per frame (`frames[i]`: that frame's positions) and an animation at
/// `fps` that shows frame i at time i / fps.
pub fn write_morph_animation(_base: &Mesh, _frames: &[Vec<Point3>], _fps: f32) -> Vec<u8> {
    Vec::new()
}
