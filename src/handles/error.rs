//! The error of handle and keyframe files.

use std::fmt;
use std::path::PathBuf;

/// What is wrong with a handle file, in one line.
#[derive(Debug)]
pub enum HandleError {
    /// The file could not be read.
    Io { path: PathBuf, source: std::io::Error },
    /// The file is not valid JSON or breaks a rule of SPEC 5.
    Invalid { path: Option<PathBuf>, message: String },
}

impl fmt::Display for HandleError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            HandleError::Io { path, source } => write!(f, "{}: {}", path.display(), source),
            HandleError::Invalid { path: Some(path), message } => write!(f, "{}: {}", path.display(), message),
            HandleError::Invalid { path: None, message } => write!(f, "handle file: {message}"),
        }
    }
}

impl std::error::Error for HandleError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            HandleError::Io { source, .. } => Some(source),
            HandleError::Invalid { .. } => None,
        }
    }
}
