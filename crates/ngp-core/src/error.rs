//! Errors of the ngp library. Each names the file (where there is one) and
//! what was wrong with it.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum NgpError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: cannot decode image: {reason}")]
    Image { path: PathBuf, reason: String },
    #[error("{path}: unsupported file type (expected {expected})")]
    UnknownExtension { path: PathBuf, expected: &'static str },
    #[error("{path}: {reason}")]
    Config { path: PathBuf, reason: String },
    #[error("invalid configuration: {0}")]
    InvalidConfig(String),
    #[error("{path}: not a valid ngp snapshot: {reason}")]
    Snapshot { path: PathBuf, reason: String },
    #[error("{path}: bad mesh: {reason}")]
    Mesh { path: PathBuf, reason: String },
    #[error(transparent)]
    Diverged(#[from] crate::train::Diverged),
    #[error("{0}")]
    Other(String),
}

impl NgpError {
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io { path: path.into(), source }
    }
}

pub type Result<T, E = NgpError> = std::result::Result<T, E>;
