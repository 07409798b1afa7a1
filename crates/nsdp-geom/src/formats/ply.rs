//! PLY (ascii, binary little- and big-endian) in and out. Placeholder: filled in by the PLY work.

use crate::{Mesh, Point3};

/// Everything a PLY held besides positions and faces.
#[derive(Debug, Clone)]
pub(crate) struct PlySource;

/// Parses a PLY file's bytes.
pub(crate) fn parse(_bytes: &[u8]) -> Result<(Mesh, PlySource), String> {
    Err("PLY is not supported yet".to_string())
}

/// The input PLY with `vertices` as positions (same encoding, every other property kept, normals recomputed).
pub(crate) fn write_like(_source: &PlySource, rest: &Mesh, vertices: &[Point3]) -> Vec<u8> {
    write_plain(&Mesh { vertices: vertices.to_vec(), faces: rest.faces.clone() })
}

/// A plain binary little-endian PLY: float x, y, z and uchar-counted int faces.
pub(crate) fn write_plain(_mesh: &Mesh) -> Vec<u8> {
    Vec::new()
}
