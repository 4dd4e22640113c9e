//! Executing predicted action chunks, shared by DP and ACT. Without temporal ensembling a
//! slot queues the first `n_action_steps` actions of a prediction and predicts again when the
//! queue runs dry (receding horizon). With it, the slot predicts every step, every prediction
//! goes into a [`TemporalEnsembler`], and the action executed is the weighted average of all
//! predictions made for the current step.

use std::collections::VecDeque;

use segbench_core::{Action, ObsHistory, PlannedTrajectory, Telemetry};

use crate::codec::{decode, decode_all, ENC_DIM};
use crate::common::ensemble::{EnsembleWeights, TemporalEnsembler};
use crate::common::error::{EngineError, Result};

/// One slot's pending actions: a queue (without TE) or overlapping predictions (with TE).
/// `te` below is the policy's `temporal_ensembling` setting, the same on every call.
#[derive(Debug, Clone)]
pub struct ChunkExecutor {
    /// Planned actions (without temporal ensembling).
    queue: VecDeque<Action>,
    /// Overlapping predictions (with temporal ensembling).
    ensemble: TemporalEnsembler,
}

impl ChunkExecutor {
    /// An empty executor.
    pub fn new() -> Self {
        ChunkExecutor {
            queue: VecDeque::new(),
            ensemble: TemporalEnsembler::new(ENC_DIM),
        }
    }
}

impl Default for ChunkExecutor {
    fn default() -> Self {
        Self::new()
    }
}

impl ChunkExecutor {
    /// Whether the slot must predict this step (every step with TE, else when the queue is
    /// empty).
    pub fn needs_prediction(&self, te: bool) -> bool {
        te || self.queue.is_empty()
    }

    /// Takes a prediction: encoded rows whose k-th row is for step `now + k`. Without TE only
    /// the first `n_action_steps` rows are queued.
    pub fn add(&mut self, te: bool, rows: &[f32], n_action_steps: usize) -> Result<()> {
        if te {
            self.ensemble.add(rows);
            return Ok(());
        }
        let n = (n_action_steps * ENC_DIM).min(rows.len());
        let actions = decode_all(&rows[..n])
            .map_err(|e| EngineError::invalid("predicted chunk", e, "decodable actions"))?;
        self.queue.extend(actions);
        Ok(())
    }

    /// The action for the current step; with TE also records in `telemetry` how many
    /// predictions were blended (`ensemble_n`).
    pub fn next_action(
        &mut self,
        te: bool,
        weights: EnsembleWeights,
        telemetry: &mut Telemetry,
    ) -> Result<Action> {
        if !te {
            return self
                .queue
                .pop_front()
                .ok_or_else(|| EngineError::invalid("action queue", "empty", "a planned action"));
        }
        telemetry
            .values
            .insert("ensemble_n".into(), self.ensemble.count_now() as f64);
        let row = self.ensemble.pop(weights).ok_or_else(|| {
            EngineError::invalid("ensemble", "empty", "a prediction for this step")
        })?;
        decode(&row).map_err(|e| EngineError::invalid("ensembled action", e, "a decodable action"))
    }
}

/// A predicted chunk (unnormalised encoded rows) as the `chunk` trajectory of detailed
/// telemetry.
pub fn chunk_plan(rows: &[f32]) -> Result<PlannedTrajectory> {
    let actions = decode_all(rows)
        .map_err(|e| EngineError::invalid("predicted chunk", e, "decodable actions"))?;
    Ok(PlannedTrajectory {
        name: "chunk".to_string(),
        actions,
    })
}

/// Appends the last `n_frames` frames of `hist` (padded with its oldest frame) to `rows`,
/// checking each frame's width: the input row of a policy conditioned on a history.
pub fn history_rows(
    hist: &ObsHistory,
    n_frames: usize,
    obs_dim: usize,
    rows: &mut Vec<f32>,
) -> Result<()> {
    history_rows_strided(hist, n_frames, 1, obs_dim, rows)
}

/// [`history_rows`] over every `stride`-th frame counted back from the newest (the frames a
/// policy saw at its decisions when it holds each action for `stride` control steps, see
/// [`crate::common::hold`]); frames before the episode start repeat its first frame.
pub fn history_rows_strided(
    hist: &ObsHistory,
    n_frames: usize,
    stride: usize,
    obs_dim: usize,
    rows: &mut Vec<f32>,
) -> Result<()> {
    if hist.frames.is_empty() {
        return Err(EngineError::invalid(
            "observation history",
            "empty",
            "at least one frame",
        ));
    }
    let newest = hist.frames.len() - 1;
    for back in (0..n_frames).rev() {
        let idx = newest.saturating_sub(back * stride.max(1));
        let f = &hist.frames[idx];
        if f.state.len() != obs_dim {
            return Err(EngineError::shape("observation", obs_dim, f.state.len()));
        }
        rows.extend_from_slice(&f.state);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use segbench_core::Observation;

    #[test]
    fn strided_history_takes_decision_frames_and_pads_with_the_first() {
        let hist = ObsHistory {
            frames: (0..6).map(|t| Observation::new(vec![t as f32])).collect(),
        };
        let rows = |n, stride| {
            let mut r = Vec::new();
            history_rows_strided(&hist, n, stride, 1, &mut r).unwrap();
            r
        };
        assert_eq!(rows(3, 1), vec![3.0, 4.0, 5.0]);
        assert_eq!(rows(3, 2), vec![1.0, 3.0, 5.0]);
        assert_eq!(rows(3, 4), vec![0.0, 1.0, 5.0]);
        let mut plain = Vec::new();
        history_rows(&hist, 8, 1, &mut plain).unwrap();
        assert_eq!(plain[..3], [0.0, 0.0, 0.0]);
        let mut r = Vec::new();
        assert!(history_rows_strided(&ObsHistory::default(), 2, 2, 1, &mut r).is_err());
        let err = history_rows(&hist, 1, 3, &mut r).unwrap_err().to_string();
        assert!(err.contains('3'), "{err}");
    }
}
