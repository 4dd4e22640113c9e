//! The environment and expert contracts.
//!
//! An [`Env`] is reset with an explicit seed and stepped with absolute [`Action`]s; misuse
//! (step before reset, after the end, non-finite actions) is an [`EnvError`], never a panic.
//! An [`Expert`] is the scripted demonstrator a task provides: it plans keyposes from
//! privileged state at creation and then maps observations to actions.

use serde::{Deserialize, Serialize};

use crate::action::Action;
use crate::error::EnvError;
use crate::obs::{ObsLayout, Observation};

/// Static description of a task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvSpec {
    /// Versioned task id, e.g. `lift_cube-v0`.
    pub id: String,
    /// Names the slices of the observation vector.
    pub obs_layout: ObsLayout,
    /// Horizon: the episode is truncated after this many control steps.
    pub max_steps: usize,
    /// Control frequency in Hz.
    pub control_hz: f32,
}

/// What one control step returns.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// Observation after the step.
    pub obs: Observation,
    /// Sparse reward: 1 on success, else 0.
    pub reward: f32,
    /// The episode ended by reaching a terminal state (success).
    pub terminated: bool,
    /// The episode ended at the horizon.
    pub truncated: bool,
    /// The task's success check holds now.
    pub success: bool,
}

/// A task environment.
pub trait Env: Send {
    /// Static description.
    fn spec(&self) -> &EnvSpec;
    /// Starts a new episode with initial state drawn from `seed`.
    fn reset(&mut self, seed: u64) -> Result<Observation, EnvError>;
    /// Applies one absolute end-effector action for one control period.
    fn step(&mut self, action: &Action) -> Result<Step, EnvError>;
    /// Full simulator state (for the dataset's `states`); bit-identical for identical runs.
    fn sim_state(&self) -> Vec<f32>;
    /// A scripted expert for the current episode (call after `reset`), if the task has one.
    fn expert(&self) -> Option<Box<dyn Expert>>;
    /// Whether reaching the success condition ends the episode (default true). Demo
    /// collection turns it off so that demos run to the expert's final keypose instead of
    /// stopping at the first frame inside the success region. Returns whether the env
    /// honours the setting.
    fn set_terminate_on_success(&mut self, terminate: bool) -> bool {
        let _ = terminate;
        false
    }
    /// Starts an episode at a recorded simulator state (a dataset's `states` row, the layout
    /// [`Env::sim_state`] returns), after a reset with `seed`. Dataset replay uses it for
    /// files that do not record their demos' seeds (robomimic's human datasets). Tasks that
    /// cannot restore a state (the native suite, whose datasets always record seeds) report
    /// [`EnvError::Unsupported`].
    fn reset_to_state(&mut self, seed: u64, state: &[f64]) -> Result<Observation, EnvError> {
        let _ = (seed, state);
        Err(EnvError::Unsupported {
            task: self.spec().id.clone(),
            what: "start at a recorded simulator state".into(),
        })
    }
    /// Parameters that recreate this env (written to the dataset's `env_args`).
    fn env_args(&self) -> serde_json::Value {
        serde_json::json!({ "env_name": self.spec().id, "type": "segbench" })
    }
}

/// A scripted demonstrator for one episode.
pub trait Expert: Send {
    /// Next action given the latest observation.
    fn act(&mut self, obs: &Observation) -> Result<Action, EnvError>;
    /// The keyposes the expert planned (so far, since it may re-plan), in execution order.
    fn planned_keyposes(&self) -> Vec<Action>;
    /// True once the expert has executed its whole plan (including the final dwell).
    fn is_done(&self) -> bool {
        false
    }
}
