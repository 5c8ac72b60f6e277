//! The crate's one error type.

use std::path::PathBuf;

/// Every fallible operation in fusionseg returns this.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Tensor shapes that do not fit the operation; the message names op and shapes.
    #[error("shape error: {0}")]
    Shape(String),
    /// A value outside what the operation accepts (NaN pose, negative size, …).
    #[error("invalid input: {0}")]
    Invalid(String),
    /// A file that could not be read or written.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file whose contents are malformed (truncated `.npy`, bad JSON, wrong dtype, …).
    #[error("{path}: {msg}")]
    Format { path: PathBuf, msg: String },
    /// Weights that do not match the architecture; lists every mismatch.
    #[error("weights do not match the model:\n  {}", .0.join("\n  "))]
    Weights(Vec<String>),
    /// No usable GPU adapter, or the GPU reported an error.
    #[error("gpu: {0}")]
    Gpu(String),
    /// Image decoding/encoding failures.
    #[error("image {path}: {msg}")]
    Image { path: PathBuf, msg: String },
}

/// Crate-wide result alias.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// I/O error attached to the path it concerns.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
    /// Format error attached to the path it concerns.
    pub fn format(path: impl Into<PathBuf>, msg: impl Into<String>) -> Self {
        Error::Format {
            path: path.into(),
            msg: msg.into(),
        }
    }
}
