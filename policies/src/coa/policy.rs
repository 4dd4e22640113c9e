//! Chain-of-Action inference (Zhang et al. 2025, "Inference" and "Execution"): every
//! control step each slot generates a chain from its current observation (head 0, latent
//! feedback, dynamic stopping; [`CoaModel::predict_chains`]), and the slot's reverse
//! temporal ensemble ([`ReverseEnsemble`]) turns it into the one action executed.
//!
//! All slots generate in one batched pass; rows leave the batch as their chains stop.
//! Inference is deterministic (no dropout, no sampling), so the episode seed has nothing to
//! draw; a slot's state is its ensemble buffer. Telemetry per slot and step: `chain_len`,
//! the stop reason as the branch (`stop_rule` / `stop_cap`), `guard_advances` (columns the
//! progress guard skipped), `ensemble_rows`, `keyframe_reset` (1 when the keyframe column
//! was executed and the segment restarted), `inference_ms` and `batch`; a step that repeats
//! a held keyframe (`keyframe_hold`, off in the paper profile) has the branch
//! `keyframe_hold` and `keyframe_hold = 1` instead.

use std::time::Instant;

use segbench_core::{Action, ObsHistory, PlannedTrajectory, Telemetry};

use crate::coa::config::CoaInference;
use crate::coa::ensemble::ReverseEnsemble;
use crate::coa::model::{CoaModel, StopReason, POLICY_NAME};
use crate::codec::{decode, decode_all, ENC_DIM};
use crate::common::error::{EngineError, Result};
use crate::common::slots::{slot_policy, SlotState, Slots};

/// A keyframe being repeated after its column was executed (`keyframe_hold`).
#[derive(Debug)]
struct Hold {
    action: Action,
    /// Unnormalised keyframe position (metres).
    target: [f32; 3],
    /// Further steps it may still be repeated.
    left: usize,
}

#[derive(Debug)]
struct Slot {
    /// `None` until the first step (the width comes from the model).
    ensemble: Option<ReverseEnsemble>,
    hold: Option<Hold>,
    telemetry: Telemetry,
}

impl SlotState for Slot {
    fn fresh(_seed: u64) -> Self {
        Slot {
            ensemble: None,
            hold: None,
            telemetry: Telemetry::default(),
        }
    }
    fn telemetry(&self) -> &Telemetry {
        &self.telemetry
    }
}

/// The CoA policy (implements [`segbench_core::Policy`]).
#[derive(Debug)]
pub struct CoaPolicy {
    model: CoaModel,
    inference: CoaInference,
    slots: Slots<Slot>,
}

impl CoaPolicy {
    /// Wraps a trained model with inference settings.
    pub fn new(model: CoaModel, inference: CoaInference) -> Result<Self> {
        crate::api::InferenceOverrides::check(&inference)?;
        Ok(CoaPolicy {
            model,
            inference,
            slots: Slots::default(),
        })
    }

    /// The inference settings in use.
    pub fn inference(&self) -> &CoaInference {
        &self.inference
    }

    /// The model.
    pub fn model(&self) -> &CoaModel {
        &self.model
    }

    /// The chain cap in use: `max_chain_len` clamped to the trained length (0 = trained).
    pub fn chain_cap(&self) -> usize {
        let trained = self.model.meta.tokens.chain_len;
        match self.inference.max_chain_len {
            0 => trained,
            c => c.min(trained),
        }
    }

    /// The stop rule's threshold, None with `dynamic_stop = false` (chains run to the cap).
    pub fn stop_threshold(&self) -> Option<f32> {
        self.inference
            .dynamic_stop
            .then_some(self.inference.stop_threshold)
    }

    fn step_batch(&mut self, obs: &[ObsHistory]) -> Result<Vec<Action>> {
        let obs_dim = self.model.meta.tokens.obs_dim;
        let mut rows = Vec::with_capacity(obs.len() * obs_dim);
        let mut positions = Vec::with_capacity(obs.len());
        for hist in obs {
            let cur = hist
                .current()
                .ok_or_else(|| EngineError::invalid("observation history", "empty", "1+ frames"))?;
            if cur.state.len() != obs_dim {
                return Err(EngineError::shape("observation", obs_dim, cur.state.len()));
            }
            rows.extend_from_slice(&cur.state);
            let p = self.model.meta.proprio.encode(&cur.state);
            positions.push([p[0], p[1], p[2]]);
        }
        let t0 = Instant::now();
        let chains = self
            .model
            .predict_chains(&rows, self.chain_cap(), self.stop_threshold())?;
        let infer_ms = t0.elapsed().as_secs_f64() * 1e3;
        let width = self.model.meta.tokens.chain_len;
        let inf = self.inference.clone();
        let detail = self.slots.detail();
        let mut actions = Vec::with_capacity(obs.len());
        for ((slot, chain), pos) in self.slots.iter_mut().zip(&chains).zip(&positions) {
            if let Some(action) = continue_hold(&mut slot.hold, pos, inf.keyframe_hold_tol) {
                // The keyframe again: this step's chain is not used (the segment ended).
                let mut t = Telemetry {
                    branch: Some("keyframe_hold".to_string()),
                    ..Default::default()
                };
                for (k, v) in [
                    ("keyframe_hold", 1.0),
                    ("inference_ms", infer_ms),
                    ("batch", obs.len() as f64),
                ] {
                    t.values.insert(k.to_string(), v);
                }
                slot.telemetry = t;
                actions.push(action);
                continue;
            }
            let ens = slot
                .ensemble
                .get_or_insert_with(|| ReverseEnsemble::new(width, ENC_DIM));
            let step = if inf.temporal_ensemble {
                ens.step(&chain.actions, inf.ensemble_gain, inf.min_progress)
            } else {
                ens.step_single(&chain.actions, inf.min_progress)
            }
            .ok_or_else(|| {
                EngineError::shape("CoA chain", format!("1..={width} actions"), chain.len())
            })?;
            let mut a = step.action.clone();
            self.model.meta.act_norm.unnormalize_slice(&mut a)?;
            let action = decode(&a)
                .map_err(|e| EngineError::invalid("CoA action", e, "a decodable action"))?;
            let mut t = Telemetry {
                branch: Some(
                    match chain.stop {
                        StopReason::Rule => "stop_rule",
                        StopReason::Cap => "stop_cap",
                    }
                    .to_string(),
                ),
                ..Default::default()
            };
            if detail {
                // The chain runs from the keyframe back to the current step; traces keep
                // trajectories in time order, so it is reversed here.
                let mut rows = chain.actions.clone();
                self.model.meta.act_norm.unnormalize_slice(&mut rows)?;
                let mut chain_actions = decode_all(&rows)
                    .map_err(|e| EngineError::invalid("CoA chain", e, "decodable actions"))?;
                t.target = chain_actions.first().copied();
                chain_actions.reverse();
                t.plans.push(PlannedTrajectory {
                    name: "chain".to_string(),
                    actions: chain_actions,
                });
            }
            for (k, v) in [
                ("chain_len", chain.len() as f64),
                ("guard_advances", step.advances as f64),
                ("ensemble_rows", step.rows as f64),
                ("keyframe_reset", f64::from(u8::from(step.keyframe))),
                ("inference_ms", infer_ms),
                ("batch", obs.len() as f64),
            ] {
                t.values.insert(k.to_string(), v);
            }
            slot.telemetry = t;
            if step.keyframe && inf.keyframe_hold > 0 {
                slot.hold = Some(Hold {
                    action,
                    target: [a[0], a[1], a[2]],
                    left: inf.keyframe_hold,
                });
            }
            actions.push(action);
        }
        Ok(actions)
    }
}

/// The held keyframe action to execute again, if the hold goes on: steps are left and the
/// end effector at `pos` is farther than `tol` from the keyframe. Ends the hold otherwise.
fn continue_hold(hold: &mut Option<Hold>, pos: &[f32; 3], tol: f32) -> Option<Action> {
    let h = hold.as_mut()?;
    let d = h
        .target
        .iter()
        .zip(pos)
        .map(|(a, b)| (a - b) * (a - b))
        .sum::<f32>()
        .sqrt();
    if h.left > 0 && d > tol {
        h.left -= 1;
        Some(h.action)
    } else {
        *hold = None;
        None
    }
}

slot_policy!(CoaPolicy, POLICY_NAME, |_p| 1);

#[cfg(test)]
mod tests {
    use super::*;

    fn held(left: usize) -> Option<Hold> {
        Some(Hold {
            action: Action::new([0.1, 0.2, 0.3], [1.0, 0.0, 0.0, 0.0], 1.0),
            target: [0.1, 0.2, 0.3],
            left,
        })
    }

    #[test]
    fn a_hold_repeats_the_keyframe_until_arrival_or_its_steps_run_out() {
        let far = [0.1, 0.2, 0.35];
        // Two steps allowed, never arriving: repeated twice, then released.
        let mut h = held(2);
        assert!(continue_hold(&mut h, &far, 0.01).is_some());
        assert!(continue_hold(&mut h, &far, 0.01).is_some());
        assert!(continue_hold(&mut h, &far, 0.01).is_none());
        assert!(h.is_none());
        // Arrival (within 1 cm) ends it at once.
        let mut h = held(5);
        let a = continue_hold(&mut h, &far, 0.01).unwrap();
        assert_eq!(a.pos(), [0.1, 0.2, 0.3]);
        assert!(continue_hold(&mut h, &[0.1, 0.2, 0.305], 0.01).is_none());
        assert!(h.is_none());
        // No hold: nothing to repeat.
        assert!(continue_hold(&mut None, &far, 0.01).is_none());
    }
}
