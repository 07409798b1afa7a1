//! Mesh files by extension (SPEC 9): OBJ, PLY, glTF 2.0 / GLB in, the same out.
//!
//! [`read_mesh`] gives the triangle [`Mesh`] the rest of nsdp works on (vertex order kept: OBJ and PLY in file
//! order, glTF primitive after primitive of the default scene, node transforms applied) and a [`MeshSource`],
//! what the file held besides positions. [`MeshSource::write`] writes new positions for the same vertices:
//! into the same format, everything but positions (and normals, recomputed) is kept as it was; into another
//! format, the plain geometry is written. Every write is atomic (temporary file, then rename).

mod atomic;
mod gltf;
mod normals;
mod obj;
mod ply;

use std::fs;
use std::path::{Path, PathBuf};

pub use self::gltf::write_morph_animation;
pub use atomic::write_atomic;
pub(crate) use atomic::write_atomic_with;
pub use normals::{carry_normals, grouped_normals, vertex_normal_groups};
pub use obj::write_obj;

use crate::{GeomError, Mesh, Point3, UpAxis};

/// A mesh file format, known by its extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Obj,
    Ply,
    /// glTF 2.0 JSON (`.gltf`).
    Gltf,
    /// Binary glTF 2.0 (`.glb`).
    Glb,
}

/// Each format's file extension (lower case), the one table [`Format::of_path`] and [`Format::extension`] read.
const EXTENSIONS: [(&str, Format); 4] =
    [("obj", Format::Obj), ("ply", Format::Ply), ("gltf", Format::Gltf), ("glb", Format::Glb)];

impl Format {
    /// The format of `path` by its extension (case-insensitive); an unknown or missing one is an error naming it.
    pub fn of_path(path: &Path) -> Result<Format, GeomError> {
        let ext = path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase());
        if let Some(&(_, format)) = EXTENSIONS.iter().find(|(e, _)| Some(*e) == ext.as_deref()) {
            return Ok(format);
        }
        let known: Vec<String> = EXTENSIONS.iter().map(|(e, _)| format!(".{e}")).collect();
        let known = known.join(", ");
        Err(GeomError::Format {
            path: path.to_path_buf(),
            message: match ext {
                Some(e) => format!("unknown mesh format `.{e}` (known: {known})"),
                None => format!("no file extension (known: {known})"),
            },
        })
    }

    /// The format of a file's bytes, for uploads that come without a name: GLB by its magic, PLY by its first
    /// line, glTF JSON by its opening brace (after any byte-order mark); anything else is read as OBJ.
    pub fn sniff(bytes: &[u8]) -> Format {
        let text = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
        if bytes.starts_with(b"glTF") {
            Format::Glb
        } else if text.starts_with(b"ply\n") || text.starts_with(b"ply\r\n") {
            Format::Ply
        } else if text.iter().find(|b| !b.is_ascii_whitespace()) == Some(&b'{') {
            Format::Gltf
        } else {
            Format::Obj
        }
    }

    /// The format's name as people write it (OBJ, PLY, glTF, GLB).
    pub fn name(self) -> &'static str {
        match self {
            Format::Obj => "OBJ",
            Format::Ply => "PLY",
            Format::Gltf => "glTF",
            Format::Glb => "GLB",
        }
    }

    /// The file extension of the format, without the dot.
    pub fn extension(self) -> &'static str {
        EXTENSIONS.iter().find(|(_, f)| *f == self).map_or("", |(e, _)| e)
    }

    /// The up axis the format's files use by convention: glTF is y-up, OBJ and PLY are taken as z-up (SPEC 9).
    pub fn default_up(self) -> UpAxis {
        match self {
            Format::Gltf | Format::Glb => UpAxis::Y,
            Format::Obj | Format::Ply => UpAxis::Z,
        }
    }

    fn is_gltf(self) -> bool {
        matches!(self, Format::Gltf | Format::Glb)
    }
}

/// What a file held besides the triangle mesh, so a writer of the same format can put it back.
#[derive(Debug, Clone)]
enum Source {
    Obj(obj::ObjSource),
    Ply(ply::PlySource),
    Gltf(gltf::GltfSource),
}

/// What a mesh file held besides its triangle mesh, kept for writing the deformed mesh back.
#[derive(Debug, Clone)]
pub struct MeshSource {
    /// The format the file was read as.
    pub format: Format,
    /// The file it came from.
    pub path: PathBuf,
    source: Source,
}

/// Reads a mesh file, its format chosen by extension: the triangle mesh (vertex order kept; see the module
/// documentation) and the rest of the file. Errors name the file and the problem.
pub fn read_mesh(path: &Path) -> Result<(Mesh, MeshSource), GeomError> {
    let format = Format::of_path(path)?;
    if format == Format::Obj {
        // Streamed: the text is not kept (the writer reads it again).
        let (mesh, source) = obj::read(path)?;
        return with_faces(mesh, Source::Obj(source), format, path);
    }
    let bytes = fs::read(path).map_err(|source| GeomError::Io { path: path.to_path_buf(), source })?;
    parse_from(&bytes, format, path, path.parent())
}

/// Parses a mesh file's bytes as `format` (no external buffers): what [`read_mesh`] does after reading.
/// Errors carry `name` as their file name.
pub fn parse_mesh(bytes: &[u8], format: Format, name: &Path) -> Result<(Mesh, MeshSource), GeomError> {
    parse_from(bytes, format, name, None)
}

/// The parser of `format` on `bytes`; `base`: the folder a glTF's external buffers are relative to.
fn parse_from(bytes: &[u8], format: Format, name: &Path, base: Option<&Path>) -> Result<(Mesh, MeshSource), GeomError> {
    let format_err = |message: String| GeomError::Format { path: name.to_path_buf(), message };
    let (mesh, source) = match format {
        Format::Obj => {
            let (mesh, source) = obj::parse(bytes.to_vec()).map_err(|e| e.with_path(name.to_path_buf()))?;
            (mesh, Source::Obj(source))
        }
        Format::Ply => {
            let (mesh, source) = ply::parse(bytes).map_err(format_err)?;
            (mesh, Source::Ply(source))
        }
        Format::Gltf | Format::Glb => {
            let (mesh, source) = gltf::parse(bytes, base).map_err(format_err)?;
            (mesh, Source::Gltf(source))
        }
    };
    with_faces(mesh, source, format, name)
}

/// The mesh and its source, or an error when it has no triangle.
fn with_faces(mesh: Mesh, source: Source, format: Format, name: &Path) -> Result<(Mesh, MeshSource), GeomError> {
    if mesh.faces.is_empty() {
        return Err(GeomError::NoFaces { path: Some(name.to_path_buf()) });
    }
    Ok((mesh, MeshSource { format, path: name.to_path_buf(), source }))
}

impl MeshSource {
    /// The bytes of `path`'s format (by extension) for `vertices`, new positions of `rest`'s vertices (the mesh
    /// read with this source, same order). Same format family as the input: the input file with positions
    /// replaced and normals carried along; another format: the plain mesh.
    pub fn encode(&self, path: &Path, rest: &Mesh, vertices: &[Point3]) -> Result<Vec<u8>, GeomError> {
        if vertices.len() != rest.vertices.len() {
            return Err(GeomError::ConnectivityMismatch {
                message: format!("{} new positions for a mesh of {} vertices", vertices.len(), rest.vertices.len()),
            });
        }
        let format = Format::of_path(path)?;
        let format_err = |message: String| GeomError::Format { path: path.to_path_buf(), message };
        Ok(match (&self.source, format) {
            (Source::Obj(source), Format::Obj) => {
                let mut out = Vec::new();
                obj::write_like(source, rest, vertices, &mut out)
                    .map_err(|source| GeomError::Io { path: path.to_path_buf(), source })?;
                out
            }
            (Source::Ply(source), Format::Ply) => ply::write_like(source, rest, vertices),
            (Source::Gltf(source), f) if f.is_gltf() => {
                gltf::write_like(source, rest, vertices, f == Format::Glb).map_err(format_err)?
            }
            _ => encode_plain(format, &Mesh { vertices: vertices.to_vec(), faces: rest.faces.clone() }),
        })
    }

    /// A GLB animation of `frames` (positions of `rest`'s vertices, one list a frame) at `fps`: from a glTF
    /// input, the input file with one morph target per frame on every deformed primitive and an animation
    /// `nsdp` that plays them (materials, skins and the file's own animations kept); from another format, the
    /// plain mesh with the morph targets ([`write_morph_animation`]).
    pub fn encode_animation(
        &self,
        path: &Path,
        rest: &Mesh,
        frames: &[Vec<Point3>],
        fps: f32,
    ) -> Result<Vec<u8>, GeomError> {
        match &self.source {
            Source::Gltf(source) => gltf::write_like_animated(source, rest, frames, fps)
                .map_err(|message| GeomError::Format { path: path.to_path_buf(), message }),
            _ => Ok(write_morph_animation(rest, frames, fps)),
        }
    }

    /// [`MeshSource::encode`], written to `path` atomically (an OBJ streams from its input file to the output).
    pub fn write(&self, path: &Path, rest: &Mesh, vertices: &[Point3]) -> Result<(), GeomError> {
        match (&self.source, Format::of_path(path)?) {
            (Source::Obj(source), Format::Obj) if vertices.len() == rest.vertices.len() => {
                write_atomic_with(path, |out| obj::write_like(source, rest, vertices, out))
            }
            _ => write_atomic(path, &self.encode(path, rest, vertices)?),
        }
    }
}

/// A plain mesh in `format`: OBJ `v`/`f` text, binary little-endian PLY, or a glTF with one mesh and smooth
/// normals.
pub fn encode_plain(format: Format, mesh: &Mesh) -> Vec<u8> {
    match format {
        Format::Obj => mesh.to_obj_string().into_bytes(),
        Format::Ply => ply::write_plain(mesh),
        Format::Gltf | Format::Glb => gltf::write_plain(mesh, format == Format::Glb),
    }
}

/// Writes a plain mesh (positions and triangles) to `path`, its format by extension: OBJ `v`/`f` text, binary
/// little-endian PLY, or a glTF with one mesh and smooth normals.
pub fn write_mesh(path: &Path, mesh: &Mesh) -> Result<(), GeomError> {
    write_atomic(path, &encode_plain(Format::of_path(path)?, mesh))
}
