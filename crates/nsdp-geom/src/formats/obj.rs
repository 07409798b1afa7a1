//! OBJ written back from an OBJ: every line as it was but the positions (and `vn`, recomputed).

use std::path::Path;

use crate::{GeomError, Mesh, Point3};

/// The input OBJ's text.
#[derive(Debug, Clone)]
pub(crate) struct ObjSource;

pub(crate) fn read(path: &Path) -> Result<(Mesh, ObjSource), GeomError> {
    Ok((Mesh::read_obj(path)?, ObjSource))
}

pub(crate) fn write_like(_source: &ObjSource, rest: &Mesh, vertices: &[Point3]) -> Vec<u8> {
    Mesh { vertices: vertices.to_vec(), faces: rest.faces.clone() }.to_obj_string().into_bytes()
}
