//! ACT inference: chunked execution with z = 0, with or without exponential temporal
//! ensembling.
//!
//! With temporal ensembling (ACT's `temporal_agg`) every slot predicts a chunk for steps
//! `t .. t + k - 1` every step and executes the weighted average of every chunk's
//! prediction for step `t`, `w_i = exp(-m * i)` with `i = 0` the oldest prediction
//! ([`EnsembleWeights::Exponential`]). Without it the slot executes `n_action_steps` of a
//! chunk, then predicts again. Inference is deterministic (z = 0, no dropout), so the
//! per-episode seed has nothing to draw; slots that predict in a step share one batched
//! forward pass.

use std::time::Instant;

use segbench_core::{Action, ObsHistory, PlannedTrajectory, Telemetry};

use crate::act::config::ActInference;
use crate::act::{ActModel, POLICY_NAME};
use crate::codec::ENC_DIM;
use crate::common::chunk_exec::{chunk_plan, ChunkExecutor};
use crate::common::ensemble::EnsembleWeights;
use crate::common::error::{EngineError, Result};
use crate::common::slots::{slot_policy, SlotState, Slots};

#[derive(Debug)]
struct Slot {
    /// Queued or overlapping predictions.
    exec: ChunkExecutor,
    /// The chunk predicted this step, for detailed telemetry.
    plan: Option<PlannedTrajectory>,
    telemetry: Telemetry,
}

impl Slot {
    fn new() -> Self {
        Slot {
            exec: ChunkExecutor::new(),
            plan: None,
            telemetry: Telemetry::default(),
        }
    }
}

impl SlotState for Slot {
    fn fresh(_seed: u64) -> Self {
        Slot::new()
    }
    fn telemetry(&self) -> &Telemetry {
        &self.telemetry
    }
}

/// The ACT-style policy (implements [`segbench_core::Policy`]).
#[derive(Debug)]
pub struct ActPolicy {
    model: ActModel,
    inference: ActInference,
    slots: Slots<Slot>,
}

impl ActPolicy {
    /// Wraps a trained model with inference settings (validated against the model).
    pub fn new(model: ActModel, inference: ActInference) -> Result<Self> {
        inference.validate(model.meta.config.chunk_size)?;
        Ok(ActPolicy {
            model,
            inference,
            slots: Slots::default(),
        })
    }

    /// The inference settings in use.
    pub fn inference(&self) -> &ActInference {
        &self.inference
    }

    /// The model.
    pub fn model(&self) -> &ActModel {
        &self.model
    }

    fn step_batch(&mut self, obs: &[ObsHistory]) -> Result<Vec<Action>> {
        let te = self.inference.temporal_ensembling;
        let obs_dim = self.model.meta.tokens.obs_dim;
        let k = self.model.meta.config.chunk_size;
        let mut predict = Vec::new();
        let mut rows = Vec::new();
        for (i, hist) in obs.iter().enumerate() {
            if self.slots[i].exec.needs_prediction(te) {
                let cur = hist.current().ok_or_else(|| {
                    EngineError::invalid("observation history", "empty", "1+ frames")
                })?;
                if cur.state.len() != obs_dim {
                    return Err(EngineError::shape("observation", obs_dim, cur.state.len()));
                }
                rows.extend_from_slice(&cur.state);
                predict.push(i);
            }
        }
        let mut infer_ms = 0.0;
        if !predict.is_empty() {
            let t0 = Instant::now();
            let out = self.model.predict(&rows)?;
            infer_ms = t0.elapsed().as_secs_f64() * 1e3;
            let cdim = k * ENC_DIM;
            for (j, &i) in predict.iter().enumerate() {
                let chunk = &out[j * cdim..(j + 1) * cdim];
                if self.slots.detail() {
                    self.slots[i].plan = Some(chunk_plan(chunk)?);
                }
                self.slots[i]
                    .exec
                    .add(te, chunk, self.inference.n_action_steps)?;
            }
        }
        let weights = EnsembleWeights::Exponential {
            m: self.inference.ensemble_m,
        };
        let mut replanned = vec![false; obs.len()];
        for &i in &predict {
            replanned[i] = true;
        }
        let mut actions = Vec::with_capacity(obs.len());
        for (i, slot) in self.slots.iter_mut().enumerate() {
            let predicted = replanned[i];
            let mut t = Telemetry::default();
            t.values
                .insert("replanned".into(), f64::from(u8::from(predicted)));
            if predicted {
                t.values.insert("inference_ms".into(), infer_ms);
                t.values.insert("batch".into(), predict.len() as f64);
            }
            let a = slot.exec.next_action(te, weights, &mut t)?;
            t.plans.extend(slot.plan.take());
            slot.telemetry = t;
            actions.push(a);
        }
        Ok(actions)
    }
}

slot_policy!(ActPolicy, POLICY_NAME, |_p| 1);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::act::{train_act, ActConfig};
    use crate::api::TrainData;
    use crate::codec::{decode, decode_all};
    use crate::samples::testutil;
    use candle_core::Device;
    use segbench_core::Observation;
    use segbench_core::Policy;

    fn model() -> (ActModel, ActConfig) {
        let mut cfg = ActConfig::quick();
        cfg.train_steps = 2;
        cfg.chunk_size = 4;
        cfg.inference.n_action_steps = 3;
        cfg.net.hidden_dim = 32;
        cfg.net.ff_dim = 64;
        let eps = testutil::episodes();
        let m = train_act(
            &TrainData {
                episodes: &eps,
                task: "t",
                obs_layout: &testutil::layout(),
                dataset_hash: "h",
                device: &Device::Cpu,
            },
            &cfg,
            &mut |_| {},
        )
        .unwrap();
        (m, cfg)
    }

    #[test]
    fn exponential_ensembling_weights_oldest_first() {
        let (m, cfg) = model();
        let eps = testutil::episodes();
        let obs = &eps[2].obs;
        // The chunks the policy will predict at steps 0, 1, 2 (deterministic, z = 0).
        let chunks: Vec<Vec<f32>> = (0..3).map(|t| m.predict(&obs[t]).unwrap()).collect();
        let m_rate = 0.3;
        let w: Vec<f64> = (0..3).map(|i| (-m_rate * i as f64).exp()).collect();
        let z: f64 = w.iter().sum();
        // Step 2 blends chunk 0's index 2 (oldest), chunk 1's index 1 and chunk 2's index 0.
        let row: Vec<f32> = (0..ENC_DIM)
            .map(|d| {
                let v = [
                    chunks[0][2 * ENC_DIM + d],
                    chunks[1][ENC_DIM + d],
                    chunks[2][d],
                ];
                (0..3).map(|i| w[i] / z * f64::from(v[i])).sum::<f64>() as f32
            })
            .collect();
        let want = decode(&row).unwrap();
        let inf = ActInference {
            ensemble_m: m_rate,
            ..cfg.inference.clone()
        };
        let mut p = ActPolicy::new(m, inf).unwrap();
        p.reset(1, 0).unwrap();
        let mut counts = Vec::new();
        for (t, o) in obs.iter().enumerate().take(6) {
            let h = ObsHistory {
                frames: vec![Observation::new(o.clone())],
            };
            let a = p.act(&[h]).unwrap();
            if t == 2 {
                assert_eq!(a[0], want);
            }
            counts.push(p.telemetry()[0].values["ensemble_n"]);
        }
        assert_eq!(counts, vec![1.0, 2.0, 3.0, 4.0, 4.0, 4.0]);
    }

    #[test]
    fn without_ensembling_executes_chunks() {
        let (m, cfg) = model();
        let eps = testutil::episodes();
        let obs = &eps[0].obs;
        let first = decode_all(&m.predict(&obs[0]).unwrap()).unwrap();
        let inf = ActInference {
            temporal_ensembling: false,
            ..cfg.inference.clone()
        };
        let mut p = ActPolicy::new(m, inf).unwrap();
        p.reset(1, 0).unwrap();
        let mut replans = Vec::new();
        for (t, o) in obs.iter().enumerate().take(7) {
            let h = ObsHistory {
                frames: vec![Observation::new(o.clone())],
            };
            let a = p.act(&[h]).unwrap();
            if t < 3 {
                assert_eq!(a[0], first[t]);
            }
            replans.push(p.telemetry()[0].values["replanned"]);
        }
        assert_eq!(replans, vec![1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0]);
        let bad = ActInference {
            n_action_steps: 5,
            ..cfg.inference.clone()
        };
        assert!(ActPolicy::new(model().0, bad).is_err());
    }
}
