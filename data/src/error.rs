//! The data crate's error type: every failure names the file (or value) it concerns.

use segbench_core::CoreError;
use thiserror::Error;

/// Errors from reading, writing and importing datasets.
#[derive(Debug, Error)]
pub enum DataError {
    /// A segbench / robomimic-layout file that cannot be read or written as asked (missing
    /// groups, wrong shapes, foreign files, HDF5 library errors), with the problem.
    #[error("dataset `{path}`: {message}")]
    Dataset { path: String, message: String },
    /// A real robomimic file the importer cannot convert (unknown controller, missing or
    /// mis-sized observation keys, arrays whose lengths disagree), with the problem.
    #[error("cannot parse `{path}`: {message}")]
    Import { path: String, message: String },
    /// A robomimic `env_name` without a segbench counterpart.
    #[error("invalid robomimic env_name: `{env_name}` (accepted: {accepted})")]
    UnknownEnvName { env_name: String, accepted: String },
    /// A value outside its accepted range or set (writer settings, demo names, env_args).
    #[error("invalid {what}: {value} (accepted: {accepted})")]
    Invalid {
        what: String,
        value: String,
        accepted: String,
    },
    /// Filesystem error with the path it concerns.
    #[error("I/O error on `{path}`: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    /// Layout / trajectory errors from core (e.g. a rollout that does not make a demo).
    #[error(transparent)]
    Core(#[from] CoreError),
}

impl DataError {
    /// A [`DataError::Dataset`] about `path`.
    pub(crate) fn dataset(path: &std::path::Path, message: impl Into<String>) -> Self {
        DataError::Dataset {
            path: path.display().to_string(),
            message: message.into(),
        }
    }

    /// A [`DataError::Io`] closure for `path`.
    pub(crate) fn io(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> Self + '_ {
        move |source| DataError::Io {
            path: path.display().to_string(),
            source,
        }
    }
}
