//! Rollout traces: what a policy saw, predicted and did at every control step of an episode,
//! so that a failure can be looked at rather than guessed (README "Traces and the HTML
//! report").
//!
//! One file per traced episode, `traces/episode_NNNN.json.gz` beside the evaluation's
//! `eval_info.json`: a gzip-compressed JSON document, [`EpisodeTrace`], whose `schema` and
//! `version` fields say how to read it. Why gzip'd JSON and not Parquet: a trace is one
//! nested record per step (observation, action, a variable number of predicted trajectories,
//! the DTE branch), which JSON holds as it is while Parquet would need it flattened into
//! list columns; every Python has `gzip` and `json` (no pyarrow needed:
//! `json.load(gzip.open(path))` is the whole reader); and the writer needs only `flate2`
//! (already in the build through `zip` / `png`), where the `arrow` / `parquet` crates would
//! add minutes to every cold build. The price is size: ~4x a columnar file, ~0.3-1 MB per
//! SegDiff episode, which is why only the first N episodes are traced.

mod io;
pub mod plot;

pub use io::{read_trace, trace_path, write_trace, TRACE_DIR};

use std::collections::BTreeMap;

use segbench_core::{Action, ObsLayout, PlannedTrajectory};
use serde::{Deserialize, Serialize};

/// `schema` of every trace file.
pub const TRACE_SCHEMA: &str = "segbench.trace";
/// Current trace layout. Readers accept this version only and name it when a file differs.
pub const TRACE_VERSION: u32 = 1;

/// One control step of a traced episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TraceStep {
    /// Control step, 0-based.
    pub t: usize,
    /// The observation the policy acted on (the current frame), laid out as `layout`.
    pub obs: Vec<f32>,
    /// The action executed (absolute pose + gripper).
    pub action: Action,
    /// Reward the environment returned for it.
    pub reward: f32,
    /// The policy's branch at this step (SegDiff: `rand`, `prior`, `merge`, `keypose`, ...).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub branch: Option<String>,
    /// The policy's scalar telemetry (SegDiff: `d_valid`, `d_mode`, `delta`, timings).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub values: BTreeMap<String, f64>,
    /// Trajectories predicted at this step (empty on steps without a prediction).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub plans: Vec<PlannedTrajectory>,
    /// The keypose / keyframe the policy was heading to.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target: Option<Action>,
    /// Policy latency of this step in ms (the batched call's time over the active slots).
    pub latency_ms: f64,
}

/// A traced episode as the rollout engine produces it (no run metadata yet).
#[derive(Debug, Clone, PartialEq)]
pub struct TracedEpisode {
    /// Episode index within the evaluation.
    pub episode: usize,
    /// Environment seed of the episode.
    pub seed: u64,
    /// Whether it succeeded.
    pub success: bool,
    /// Every control step.
    pub steps: Vec<TraceStep>,
}

/// One trace file: the episode with what it belongs to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeTrace {
    /// Always [`TRACE_SCHEMA`].
    pub schema: String,
    /// [`TRACE_VERSION`] at writing.
    pub version: u32,
    /// Task id.
    pub task: String,
    /// Policy registry name.
    pub policy: String,
    /// Checkpoint weights evaluated.
    pub checkpoint: String,
    /// Inference overrides in effect.
    pub overrides: BTreeMap<String, String>,
    /// Layout of `obs` in every step (field names and ranges).
    pub layout: ObsLayout,
    /// Episode index within the evaluation.
    pub episode: usize,
    /// Environment seed.
    pub seed: u64,
    /// Whether the episode succeeded.
    pub success: bool,
    /// Every control step.
    pub steps: Vec<TraceStep>,
}

impl EpisodeTrace {
    /// The end-effector positions of every step, if the layout names them (`eef_pos` on
    /// native tasks, `robot0_eef_pos` on robosuite).
    pub fn eef_path(&self) -> Option<Vec<[f32; 3]>> {
        let f = self
            .layout
            .field("eef_pos")
            .or_else(|_| self.layout.field("robot0_eef_pos"))
            .ok()?;
        let r = f.start..f.start + 3;
        self.steps
            .iter()
            .map(|s| s.obs.get(r.clone()).map(|p| [p[0], p[1], p[2]]))
            .collect()
    }

    /// The observed gripper closure per step, where the layout has a `gripper` field.
    pub fn gripper(&self) -> Option<Vec<f32>> {
        let g = self.layout.field("gripper").ok()?.start;
        self.steps.iter().map(|s| s.obs.get(g).copied()).collect()
    }

    /// How many steps took each branch, in name order.
    pub fn branch_counts(&self) -> BTreeMap<String, usize> {
        let mut out = BTreeMap::new();
        for s in &self.steps {
            if let Some(b) = &s.branch {
                *out.entry(b.clone()).or_default() += 1;
            }
        }
        out
    }
}
