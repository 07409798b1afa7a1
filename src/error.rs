//! The errors of the nsdp library, each one line naming the input that was wrong.

use std::fmt;

use nsdp_geom::GeomError;
use nsdp_nn::LoadError;

use crate::handles::HandleError;

/// Why a deformation (or another command) failed.
#[derive(Debug)]
pub enum Error {
    /// A mesh file was unreadable or malformed.
    Mesh(GeomError),
    /// A handle file was unreadable, malformed or does not fit the mesh.
    Handles(HandleError),
    /// A model file was refused; `source` names the file.
    Model { source: String, error: LoadError },
    /// Any other bad input or option.
    Input(String),
    /// Writing an output failed.
    Output(String),
    /// A failure that no input should cause (a solver that could not factorise, a bug).
    Internal(String),
    /// Jobs of a batch failed (each reported on its own line); `code` is the worst one's exit status.
    Batch { failed: usize, code: i32 },
}

impl Error {
    /// Exit status of the CLI (SPEC 6): 2 for bad input or usage, 1 for internal failure.
    pub fn exit_code(&self) -> i32 {
        match self {
            Error::Output(_) | Error::Internal(_) => 1,
            Error::Batch { code, .. } => *code,
            _ => 2,
        }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Mesh(e) => write!(f, "{e}"),
            Error::Handles(e) => write!(f, "{e}"),
            Error::Model { source, error } => write!(f, "{source}: {error}"),
            Error::Input(why) | Error::Output(why) | Error::Internal(why) => write!(f, "{why}"),
            Error::Batch { failed, .. } => write!(f, "{failed} jobs failed (see their result lines)"),
        }
    }
}

impl std::error::Error for Error {}

impl From<GeomError> for Error {
    fn from(e: GeomError) -> Self {
        Error::Mesh(e)
    }
}

impl From<HandleError> for Error {
    fn from(e: HandleError) -> Self {
        Error::Handles(e)
    }
}
