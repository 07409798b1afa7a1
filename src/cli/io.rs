//! The source mesh of a deformation read and checked, and write failures mapped to their exit status.

use std::path::Path;

use nsdp::{Error, GeomError, Mesh, MeshSource};

/// The source mesh of a deformation, read and refused (naming the file) when it has no surface
/// ([`Mesh::check_surface`]), before its handles are resolved or a network runs.
pub(super) fn read_source(path: &Path) -> Result<(Mesh, MeshSource), Error> {
    let (mesh, source) = nsdp::read_mesh(path)?;
    has_surface(&mesh, path)?;
    Ok((mesh, source))
}

/// [`Mesh::check_surface`], the error naming `path`.
pub(super) fn has_surface(mesh: &Mesh, path: &Path) -> Result<(), Error> {
    mesh.check_surface().map_err(|e| Error::Mesh(e.with_path(path.to_path_buf())))
}

/// A failure to write: the disk's is exit 1 (SPEC 6), a mesh that the output format cannot hold is bad input.
pub(super) fn output_error(e: GeomError) -> Error {
    match e {
        GeomError::Io { .. } => Error::Output(e.to_string()),
        other => Error::Mesh(other),
    }
}
