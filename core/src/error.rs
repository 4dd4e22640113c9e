//! Error types of the core crate: layout / trajectory errors and environment errors.

use thiserror::Error;

/// Errors from core data handling: layouts and trajectory math.
#[derive(Debug, Error)]
pub enum CoreError {
    /// An observation field name that the layout does not have.
    #[error("unknown observation field `{name}`; layout has: {}", known.join(", "))]
    UnknownObsField { name: String, known: Vec<String> },
    /// The flat vector is shorter than the layout requires.
    #[error("observation too short for field `{field}`: needs {needed} values, has {got}")]
    ObsTooShort {
        field: String,
        needed: usize,
        got: usize,
    },
    /// A value outside its accepted range or set.
    #[error("invalid {what}: {value} (accepted: {accepted})")]
    Invalid {
        what: String,
        value: String,
        accepted: String,
    },
    /// A trajectory too short or otherwise unusable for the requested operation.
    #[error("trajectory error: {0}")]
    Trajectory(String),
}

/// Errors an environment reports instead of panicking.
#[derive(Debug, Error)]
pub enum EnvError {
    /// `step` called before the first `reset`.
    #[error("step called before reset")]
    NotReset,
    /// `step` called after the episode terminated or was truncated.
    #[error("step called after the episode ended (terminated or truncated); call reset first")]
    AfterEnd,
    /// An action component is NaN or infinite.
    #[error("non-finite action component {index}: {value}")]
    NonFiniteAction { index: usize, value: f32 },
    /// An action of the wrong length.
    #[error("action has {got} values, expected {expected}")]
    BadActionLength { got: usize, expected: usize },
    /// Unknown task id.
    #[error("unknown task `{id}`; known tasks: {}", known.join(", "))]
    UnknownTask { id: String, known: Vec<String> },
    /// The task cannot do what was asked (e.g. start at a recorded simulator state).
    #[error("task `{task}` cannot {what}")]
    Unsupported { task: String, what: String },
    /// Anything a backend (physics, Python) reports, with the task it concerns.
    #[error("task `{task}`: {message}")]
    Backend { task: String, message: String },
    /// Layout / data errors bubbling up from core.
    #[error(transparent)]
    Core(#[from] CoreError),
}
