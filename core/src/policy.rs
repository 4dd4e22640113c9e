//! The policy contract the harness drives.
//!
//! A [`Policy`] acts for `n_envs` environments stepping in lockstep: one `act` call gets
//! every environment's observation history and returns one absolute [`Action`] per
//! environment, so inference is batched across environments. Per-environment state (action
//! buffers, segment progress) lives inside the policy, indexed by environment slot, and
//! every slot draws randomness from its own seeded stream so that a batched call equals the
//! same calls made one environment at a time.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::action::Action;
use crate::error::CoreError;
use crate::obs::Observation;

/// Recent observations of one environment, oldest first; the last one is the current.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ObsHistory {
    /// Frames in time order (oldest first).
    pub frames: Vec<Observation>,
}

impl ObsHistory {
    /// The current (latest) observation, if any.
    pub fn current(&self) -> Option<&Observation> {
        self.frames.last()
    }

    /// The last `n` frames, padding at the front by repeating the oldest frame
    /// (diffusion_policy's convention at episode start).
    pub fn last_n(&self, n: usize) -> Result<Vec<&Observation>, PolicyError> {
        let first = self.frames.first().ok_or(PolicyError::EmptyHistory)?;
        let have = self.frames.len();
        Ok((0..n)
            .map(|i| {
                let back = n - i; // 1-based distance from the end
                if back > have {
                    first
                } else {
                    &self.frames[have - back]
                }
            })
            .collect())
    }
}

/// Per-step diagnostics of one environment slot (SegDiff: d_valid, d_mode, DTE branch).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Telemetry {
    /// Named scalar values of the last step (e.g. `d_valid`, `d_mode`, `latency_ms`).
    pub values: BTreeMap<String, f64>,
    /// Name of the discrete branch taken in the last step, if the policy has branches.
    pub branch: Option<String>,
    /// Trajectories the policy predicted in the last step (SegDiff: `tau_rand`, `tau_prior`,
    /// `buffer`, `executed`; chunked policies: `chunk`), in absolute action space. Filled
    /// only after [`Policy::set_detailed_telemetry`]`(true)`: rollout traces need them, a
    /// plain evaluation does not pay for decoding and copying them.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub plans: Vec<PlannedTrajectory>,
    /// The keypose (segment end) or keyframe the policy is heading to, where it has one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target: Option<Action>,
}

/// One named trajectory a policy predicted at a control step (see [`Telemetry::plans`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlannedTrajectory {
    /// What the trajectory is (`tau_rand`, `tau_prior`, `buffer`, `executed`, `chunk`, ...).
    pub name: String,
    /// Its actions, first = the next step's.
    pub actions: Vec<Action>,
}

/// Errors a policy reports to the harness.
#[derive(Debug, Error)]
pub enum PolicyError {
    /// `act` got a different number of environments than `reset` announced.
    #[error("policy got {got} observation histories, expected {expected} (one per env slot)")]
    BatchSize { expected: usize, got: usize },
    /// `act` got an empty observation history.
    #[error("empty observation history")]
    EmptyHistory,
    /// `act` called before `reset`.
    #[error("policy `{policy}`: act called before reset")]
    NotReset { policy: String },
    /// Anything the ML backend or policy logic reports, with the policy it concerns.
    #[error("policy `{policy}`: {message}")]
    Backend { policy: String, message: String },
    /// Observation layout problems.
    #[error(transparent)]
    Core(#[from] CoreError),
}

/// A control policy acting for a batch of environments in lockstep.
pub trait Policy: Send {
    /// Registry name (e.g. `segdiff`, `dp`, `act`).
    fn name(&self) -> &str;
    /// How many past observations the policy conditions on (h in the paper).
    fn n_obs_steps(&self) -> usize;
    /// Starts new episodes in all `n_envs` slots; slot `i` derives its random stream from
    /// `(seed, i)`.
    fn reset(&mut self, n_envs: usize, seed: u64) -> Result<(), PolicyError>;
    /// Starts a new episode in slot `slot` only (the others keep their state).
    fn reset_slot(&mut self, slot: usize, seed: u64) -> Result<(), PolicyError>;
    /// One action per environment slot.
    fn act(&mut self, obs: &[ObsHistory]) -> Result<Vec<Action>, PolicyError>;
    /// Diagnostics of the last `act`, one entry per slot.
    fn telemetry(&self) -> Vec<Telemetry> {
        Vec::new()
    }
    /// Asks for [`Telemetry::plans`] and [`Telemetry::target`] from now on (rollout traces);
    /// policies without predicted trajectories ignore it. Never changes the actions.
    fn set_detailed_telemetry(&mut self, _on: bool) {}
    /// What the policy resolved at load that a result should record (SegDiff: delta, the
    /// statistic it came from, the IS / SS and sample count it was measured at); `Null`
    /// when there is nothing. `segbench eval` writes it into eval_info.json.
    fn info(&self) -> serde_json::Value {
        serde_json::Value::Null
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn last_n_pads_with_oldest() {
        let h = ObsHistory {
            frames: vec![Observation::new(vec![1.0]), Observation::new(vec![2.0])],
        };
        let v: Vec<f32> = h.last_n(3).unwrap().iter().map(|o| o.state[0]).collect();
        assert_eq!(v, vec![1.0, 1.0, 2.0]);
        let v: Vec<f32> = h.last_n(1).unwrap().iter().map(|o| o.state[0]).collect();
        assert_eq!(v, vec![2.0]);
        assert!(ObsHistory::default().last_n(2).is_err());
    }
}
