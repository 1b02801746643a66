//! The library's typed errors. Every error that comes from user data names the file (when there is
//! one) and what is wrong with it; the binary adds context and reports each error once.

use std::path::PathBuf;

/// Result with the library's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Everything that can go wrong in weavemap.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The operating system refused a read or a write. The OS message is part of this error's own
    /// text (not a separate source), so a report with the whole chain shows it once.
    #[error("{}: {cause}", path.display())]
    Io { path: PathBuf, cause: std::io::Error },
    /// A file's contents are malformed: truncated data, a header that contradicts itself or the
    /// data size, slices of different sizes.
    #[error("{}: {reason}", path.display())]
    Format { path: PathBuf, reason: String },
    /// A well-formed file uses a feature weavemap does not read (a dtype, a compression).
    #[error("{}: unsupported {what}", path.display())]
    Unsupported { path: PathBuf, what: String },
    /// An argument or a configuration value is invalid (a ROI outside the volume, a bad preset).
    #[error("{0}")]
    InvalidInput(String),
    /// The data cannot support the requested analysis (a constant or NaN volume, no periodicity).
    #[error("{0}")]
    Data(String),
    /// A numerical procedure failed (divergence, a singular system).
    #[error("{0}")]
    Numerical(String),
}

impl Error {
    /// An [`Error::Io`] for `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io { path: path.into(), cause: source }
    }

    /// An [`Error::Format`] for `path`.
    pub fn format(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Error::Format { path: path.into(), reason: reason.into() }
    }

    /// An [`Error::Unsupported`] for `path`.
    pub fn unsupported(path: impl Into<PathBuf>, what: impl Into<String>) -> Self {
        Error::Unsupported { path: path.into(), what: what.into() }
    }
}
