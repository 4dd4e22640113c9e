//! The engine's error type. Every failure names what was wrong (the bad value, the tensor,
//! the file) and what was accepted, so a misconfigured run explains itself without a
//! debugger. Policies convert it into `segbench_core::PolicyError` at their boundary
//! with [`EngineError::into_policy_error`].

use std::path::PathBuf;

use thiserror::Error;

/// Result alias used across the engine.
pub type Result<T, E = EngineError> = std::result::Result<T, E>;

/// Errors of the diffusion engine, networks, optimizer and checkpoint I/O.
#[derive(Debug, Error)]
pub enum EngineError {
    /// A configuration value outside its accepted range or set.
    #[error("invalid {field}: {value} (accepted: {accepted})")]
    InvalidConfig {
        /// Dotted name of the field (e.g. `transformer.n_head`).
        field: String,
        /// The offending value, formatted.
        value: String,
        /// What would have been accepted.
        accepted: String,
    },
    /// A tensor or slice argument with the wrong shape.
    #[error("shape mismatch for {what}: expected {expected}, got {got}")]
    Shape {
        /// Which argument (e.g. `x_k`, `cond`).
        what: String,
        /// Expected shape, formatted.
        expected: String,
        /// Actual shape, formatted.
        got: String,
    },
    /// A tensor operation failed inside candle.
    #[error("tensor operation failed: {0}")]
    Candle(#[from] candle_core::Error),
    /// Filesystem error with the path it concerns.
    #[error("I/O error on `{path}`: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// JSON (de)serialisation error with the file it concerns.
    #[error("JSON error in `{path}`: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: serde_json::Error,
    },
    /// A checkpoint file that is missing, truncated, corrupt or inconsistent with its sidecar.
    #[error("checkpoint `{path}`: {message}")]
    Checkpoint {
        /// The weights or sidecar file.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// A checkpoint tensor that does not fit the constructed model.
    #[error("checkpoint `{path}`, tensor `{tensor}`: {message}")]
    CheckpointTensor {
        /// The weights file.
        path: PathBuf,
        /// The tensor name.
        tensor: String,
        /// What does not match (missing, unexpected, shape, dtype).
        message: String,
    },
    /// Compute-thread configuration problems.
    #[error("compute threads: {0}")]
    Threads(String),
    /// Demonstration data the trajectory code rejected (keyposes, AWE waypoints, ...); the
    /// message names the demo and field.
    #[error(transparent)]
    Data(#[from] segbench_core::CoreError),
}

impl EngineError {
    /// Shorthand for [`EngineError::InvalidConfig`].
    pub fn invalid(
        field: impl Into<String>,
        value: impl std::fmt::Display,
        accepted: impl Into<String>,
    ) -> Self {
        Self::InvalidConfig {
            field: field.into(),
            value: value.to_string(),
            accepted: accepted.into(),
        }
    }

    /// Shorthand for [`EngineError::Shape`].
    pub fn shape(
        what: impl Into<String>,
        expected: impl std::fmt::Debug,
        got: impl std::fmt::Debug,
    ) -> Self {
        Self::Shape {
            what: what.into(),
            expected: format!("{expected:?}"),
            got: format!("{got:?}"),
        }
    }

    /// Wraps this error as the harness-facing `segbench_core::PolicyError::Backend` of `policy`.
    pub fn into_policy_error(self, policy: &str) -> segbench_core::PolicyError {
        segbench_core::PolicyError::Backend {
            policy: policy.to_string(),
            message: self.to_string(),
        }
    }
}
