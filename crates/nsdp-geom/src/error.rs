use std::fmt;
use std::path::PathBuf;

/// Everything that can be wrong with a geometry input. Display names the file (when there is one) and what
/// was wrong with it, in one line.
#[derive(Debug)]
pub enum GeomError {
    /// The file could not be read or written.
    Io { path: PathBuf, source: std::io::Error },
    /// A malformed OBJ statement; `line` is 1-based.
    Obj { path: Option<PathBuf>, line: usize, message: String },
    /// A malformed or unsupported mesh file (PLY, glTF) or an unknown extension.
    Format { path: PathBuf, message: String },
    /// The OBJ text parsed but holds no triangle.
    NoFaces { path: Option<PathBuf> },
    /// The mesh has faces but no surface: every face is degenerate, or their total area is negligible for the
    /// mesh's size ([`crate::Mesh::check_surface`]). `why` says which, with the numbers.
    NoSurface { path: Option<PathBuf>, why: String },
    /// Two meshes that must share connectivity (SPEC 7) do not.
    ConnectivityMismatch { message: String },
    /// A Laplacian or ARAP solve could not be set up (a caller's inconsistent inputs, or a matrix that is not
    /// positive definite).
    Solver(String),
}

impl GeomError {
    /// Attach the file an error came from (parse and surface errors are produced without one).
    pub fn with_path(self, file: PathBuf) -> GeomError {
        match self {
            GeomError::Obj { line, message, .. } => GeomError::Obj { path: Some(file), line, message },
            GeomError::NoFaces { .. } => GeomError::NoFaces { path: Some(file) },
            GeomError::NoSurface { why, .. } => GeomError::NoSurface { path: Some(file), why },
            other => other,
        }
    }
}

fn name(path: &Option<PathBuf>) -> String {
    match path {
        Some(p) => p.display().to_string(),
        None => "<obj text>".to_string(),
    }
}

impl fmt::Display for GeomError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            GeomError::Io { path, source } => write!(f, "{}: {}", path.display(), source),
            GeomError::Obj { path, line, message } => write!(f, "{}: line {}: {}", name(path), line, message),
            GeomError::Format { path, message } => write!(f, "{}: {}", path.display(), message),
            GeomError::NoFaces { path } => {
                write!(f, "{}: the mesh has no faces (a triangle mesh is needed)", name(path))
            }
            GeomError::NoSurface { path, why } => {
                if let Some(p) = path {
                    write!(f, "{}: ", p.display())?;
                }
                write!(f, "the mesh has no surface ({why}): it has no model space and nothing to sample")
            }
            GeomError::ConnectivityMismatch { message } => write!(f, "meshes do not share connectivity: {message}"),
            GeomError::Solver(message) => write!(f, "geometry solver: {message}"),
        }
    }
}

impl std::error::Error for GeomError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            GeomError::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}
