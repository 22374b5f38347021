//! The error type of every reader and writer in this crate. Each variant names the file.

use std::path::{Path, PathBuf};

/// Errors from reading or writing project files. Every variant carries the path involved so
/// that a user sees which file is wrong and why.
#[derive(Debug, thiserror::Error)]
pub enum CoreError {
    /// The file could not be opened, read, written or renamed.
    #[error("{}: {cause}", path.display())]
    Io {
        path: PathBuf,
        cause: std::io::Error,
    },
    /// The image decoder or encoder failed (truncated file, unknown format, ...).
    #[error("{}: cannot decode or encode image: {cause}", path.display())]
    Image {
        path: PathBuf,
        cause: image::ImageError,
    },
    /// A JSON file is malformed or lacks a field.
    #[error("{}: invalid JSON: {cause}", path.display())]
    Json {
        path: PathBuf,
        cause: serde_json::Error,
    },
    /// The file is readable but its content violates the format (wrong bit depth, label id
    /// above 40, missing PLY property, ...).
    #[error("{}: {message}", path.display())]
    Format { path: PathBuf, message: String },
    /// Two images that must share a size do not.
    #[error("{}: size {}x{} does not match {} ({}x{})", path.display(), found.0, found.1, what, expected.0, expected.1)]
    SizeMismatch {
        path: PathBuf,
        what: String,
        expected: (usize, usize),
        found: (usize, usize),
    },
    /// The data is well formed but unusable (empty, all invalid, degenerate).
    #[error("{}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },
}

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, CoreError>;

impl CoreError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        CoreError::Io {
            path: path.to_path_buf(),
            cause: source,
        }
    }
    pub(crate) fn format(path: &Path, message: impl Into<String>) -> Self {
        CoreError::Format {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
    /// Data that is well formed but unusable (empty, all-invalid, degenerate).
    pub fn invalid(path: &Path, message: impl Into<String>) -> Self {
        CoreError::Invalid {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
}
