//! Errors of the ngp library. Each names the file (where there is one) and
//! what was wrong with it.

use std::path::PathBuf;

/// Everything that can go wrong in ngp-core. The `Display` text is meant
/// for a person: it starts with the file concerned, where there is one.
#[derive(Debug, thiserror::Error)]
pub enum NgpError {
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory concerned.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// An image could not be decoded or written, or a scene's image is
    /// missing or empty.
    #[error("{path}: cannot decode image: {reason}")]
    Image {
        /// The image file.
        path: PathBuf,
        /// What was wrong with it.
        reason: String,
    },
    /// A file's extension names no format that the reader or writer knows.
    #[error("{path}: unsupported file type (expected {expected})")]
    UnknownExtension {
        /// The file.
        path: PathBuf,
        /// The extensions that are supported, for the message.
        expected: &'static str,
    },
    /// A preset, scene description or depth map is malformed, holds invalid
    /// values or does not match the rest of the scene.
    #[error("{path}: {reason}")]
    Config {
        /// The file.
        path: PathBuf,
        /// What was wrong, naming the key where there is one.
        reason: String,
    },
    /// A configuration (not read from a file) is out of range, or a run
    /// would not fit in memory; the message says which value and why.
    #[error("invalid configuration: {0}")]
    InvalidConfig(String),
    /// A snapshot cannot be read (truncated, corrupt, another kind of model
    /// or format version) or refuses to be written (non-finite values).
    #[error("{path}: not a valid ngp snapshot: {reason}")]
    Snapshot {
        /// The snapshot file.
        path: PathBuf,
        /// What was wrong with it.
        reason: String,
    },
    /// A mesh file cannot be parsed or holds no usable triangles.
    #[error("{path}: bad mesh: {reason}")]
    Mesh {
        /// The mesh file.
        path: PathBuf,
        /// What was wrong with it.
        reason: String,
    },
    /// Training met a NaN or infinite loss.
    #[error(transparent)]
    Diverged(#[from] crate::train::Diverged),
    /// Anything else, described by the message (a mesh extraction that
    /// found no surface, a folder that is not a scene, invalid options of a
    /// synthetic scene, ...).
    #[error("{0}")]
    Other(String),
}

impl NgpError {
    /// An [`NgpError::Io`] about `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io { path: path.into(), source }
    }
}

/// `std::result::Result` with [`NgpError`] as the default error type.
pub type Result<T, E = NgpError> = std::result::Result<T, E>;
