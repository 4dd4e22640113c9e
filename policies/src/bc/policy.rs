//! BC inference: each slot predicts a chunk from its observation history, executes the first
//! `n_action_steps` actions, then predicts again. Inference is deterministic (no sampling),
//! so the per-episode seed has nothing to draw; slots that predict in a step share one
//! batched forward pass.

use std::time::Instant;

use segbench_core::{Action, ObsHistory, Telemetry};

use crate::bc::config::BcInference;
use crate::bc::model::{BcModel, POLICY_NAME};
use crate::codec::ENC_DIM;
use crate::common::chunk_exec::{history_rows, ChunkExecutor};
use crate::common::ensemble::EnsembleWeights;
use crate::common::error::Result;
use crate::common::slots::{slot_policy, SlotState, Slots};

#[derive(Debug, Default)]
struct Slot {
    /// Queued actions of the last chunk.
    exec: ChunkExecutor,
    telemetry: Telemetry,
}

impl SlotState for Slot {
    fn fresh(_seed: u64) -> Self {
        Slot::default()
    }
    fn telemetry(&self) -> &Telemetry {
        &self.telemetry
    }
}

/// The BC policy (implements [`segbench_core::Policy`]).
#[derive(Debug)]
pub struct BcPolicy {
    model: BcModel,
    inference: BcInference,
    slots: Slots<Slot>,
}

impl BcPolicy {
    /// Wraps a trained model with inference settings (validated against the model).
    pub fn new(model: BcModel, inference: BcInference) -> Result<Self> {
        inference.validate(model.meta.config.chunk_size)?;
        Ok(BcPolicy {
            model,
            inference,
            slots: Slots::default(),
        })
    }

    fn step_batch(&mut self, obs: &[ObsHistory]) -> Result<Vec<Action>> {
        let (h, obs_dim) = (self.model.meta.config.n_obs_steps, self.model.meta.obs_dim);
        let mut predict = Vec::new();
        let mut rows = Vec::new();
        for (i, hist) in obs.iter().enumerate() {
            if self.slots[i].exec.needs_prediction(false) {
                history_rows(hist, h, obs_dim, &mut rows)?;
                predict.push(i);
            }
        }
        let mut infer_ms = 0.0;
        if !predict.is_empty() {
            let t0 = Instant::now();
            let out = self.model.predict(&rows)?;
            infer_ms = t0.elapsed().as_secs_f64() * 1e3;
            let cdim = self.model.meta.config.chunk_size * ENC_DIM;
            for (j, &i) in predict.iter().enumerate() {
                let chunk = &out[j * cdim..(j + 1) * cdim];
                self.slots[i]
                    .exec
                    .add(false, chunk, self.inference.n_action_steps)?;
            }
        }
        let mut actions = Vec::with_capacity(obs.len());
        for (i, slot) in self.slots.iter_mut().enumerate() {
            let predicted = predict.contains(&i);
            let mut t = Telemetry::default();
            t.values
                .insert("replanned".into(), f64::from(u8::from(predicted)));
            if predicted {
                t.values.insert("inference_ms".into(), infer_ms);
                t.values.insert("batch".into(), predict.len() as f64);
            }
            actions.push(
                slot.exec
                    .next_action(false, EnsembleWeights::Uniform, &mut t)?,
            );
            slot.telemetry = t;
        }
        Ok(actions)
    }
}

slot_policy!(BcPolicy, POLICY_NAME, |p| p.model.meta.config.n_obs_steps);
