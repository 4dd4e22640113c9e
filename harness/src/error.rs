//! Errors of the harness library (the binary wraps them in `anyhow`).

use thiserror::Error;

/// Everything the harness library can fail with, with the path or value concerned.
#[derive(Debug, Error)]
pub enum HarnessError {
    /// Filesystem error.
    #[error("I/O error on `{path}`: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    /// Malformed file content (JSON, TOML, CSV).
    #[error("cannot parse `{path}`: {message}")]
    Format { path: String, message: String },
    /// A configuration value outside what is accepted.
    #[error("invalid {what}: `{value}` (accepted: {accepted})")]
    Invalid {
        what: String,
        value: String,
        accepted: String,
    },
    /// Environment errors.
    #[error(transparent)]
    Env(#[from] segbench_core::EnvError),
    /// Policy errors.
    #[error(transparent)]
    Policy(#[from] segbench_core::PolicyError),
    /// Core data errors.
    #[error(transparent)]
    Core(#[from] segbench_core::CoreError),
    /// A benchmark's own computation failed (not a policy's: e.g. the sgemm peak).
    #[error("benchmark {what} failed: {message}")]
    Bench { what: String, message: String },
    /// Dataset errors (reading, writing, importing robomimic files).
    #[error(transparent)]
    Data(#[from] segbench_data::DataError),
}

/// Converts a policy-engine error into a harness error naming the policy.
pub fn policy_err(policy: &str, e: segbench_policies::EngineError) -> HarnessError {
    HarnessError::Policy(e.into_policy_error(policy))
}

/// A closure turning an I/O error on `path` into [`HarnessError::Io`].
pub fn io_err(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> HarnessError + '_ {
    move |source| HarnessError::Io {
        path: path.display().to_string(),
        source,
    }
}
