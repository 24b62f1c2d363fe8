//! Errors of the library. Algorithmic outcomes (a solver that did not converge) are status enums
//! of their modules; this type is for bad input and I/O.

use std::path::PathBuf;

/// An error in input data or configuration. Every variant names what was wrong and where.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("unknown car `{name}` (valid: {valid})")]
    UnknownCar { name: String, valid: String },

    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    #[error("{path}:{line}:{field}: {message}")]
    Parse { path: PathBuf, line: usize, field: usize, message: String },

    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },

    /// Two things that must agree in size do not.
    #[error("{what}: expected {expected}, found {found}")]
    Mismatch { what: String, expected: usize, found: usize },

    #[error("invalid value: {0}")]
    Value(String),
}

impl Error {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io { path: path.into(), source }
    }
    pub(crate) fn parse(
        path: impl Into<PathBuf>,
        line: usize,
        field: usize,
        message: impl Into<String>,
    ) -> Self {
        Error::Parse { path: path.into(), line, field, message: message.into() }
    }
    pub(crate) fn invalid(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Error::Invalid { path: path.into(), message: message.into() }
    }
}

/// Result with the library's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
