//! Errors of the library. Algorithmic outcomes (a solver that did not converge) are status enums
//! of their modules; this type is for bad input, configuration and I/O.
//!
//! A setting is named by the library's own name for it (`scenario.duration`, `sqp.tol`,
//! `governor.rho`), never by a command-line flag: the CLI maps fields to its flags.

use std::path::PathBuf;

/// An error in input data or configuration. Every variant names what was wrong and where.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A setting outside its valid range.
    #[error("{field} = {value}: expected {expected}")]
    Setting {
        /// The library's name of the setting, e.g. `scenario.duration`.
        field: String,
        /// The value given.
        value: String,
        /// What a valid value is, e.g. `in (0, 3600] s`.
        expected: String,
    },

    /// A name that is not one of the valid ones (a car, a tier, a solver, ...).
    #[error("unknown {what} `{name}` (valid: {valid})")]
    UnknownName {
        /// What kind of name, e.g. `car`.
        what: String,
        /// The name given.
        name: String,
        /// The valid names, comma separated.
        valid: String,
    },

    /// Two things that must agree in size do not.
    #[error("{what}: expected {expected}, found {found}")]
    Mismatch {
        /// What disagrees, e.g. `audit: weights for the library's specialists`.
        what: String,
        /// The size required.
        expected: usize,
        /// The size given.
        found: usize,
    },

    /// A request this build or configuration cannot serve (a cargo feature not compiled in, a
    /// controller that needs a library it was not given).
    #[error("{0}")]
    Unsupported(String),

    /// A graph could not be compiled to a tape.
    #[error("compiling {what}: {source}")]
    Compile {
        /// Which function, e.g. `the stage function`.
        what: String,
        /// The graph's error.
        #[source]
        source: sx::SxError,
    },

    /// An algorithm failed during set-up (training diverged, IPOPT refused the problem).
    #[error("{0}")]
    Failed(String),

    /// A file or folder could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },

    /// A text file with a malformed entry.
    #[error("{path}:{line}:{field}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// Line, from 1.
        line: usize,
        /// Field (column), from 1.
        field: usize,
        /// What is wrong.
        message: String,
    },

    /// A file whose content is invalid as a whole.
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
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
    /// A [`Error::Setting`].
    pub fn setting(
        field: impl Into<String>,
        value: impl std::fmt::Display,
        expected: impl Into<String>,
    ) -> Self {
        let value = value.to_string();
        // a number of many digits (1e308 printed in full) is shown in scientific notation
        let value = match value.parse::<f64>() {
            Ok(v) if value.len() > 24 && v.is_finite() => format!("{v:e}"),
            _ => value,
        };
        Error::Setting { field: field.into(), value, expected: expected.into() }
    }
    /// An [`Error::UnknownName`].
    pub fn unknown(what: impl Into<String>, name: impl Into<String>, valid: impl Into<String>) -> Self {
        Error::UnknownName { what: what.into(), name: name.into(), valid: valid.into() }
    }
    /// An [`Error::Compile`].
    pub(crate) fn compile(what: impl Into<String>) -> impl FnOnce(sx::SxError) -> Self {
        let what = what.into();
        move |source| Error::Compile { what, source }
    }
}

/// Result with the library's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
