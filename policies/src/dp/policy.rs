//! DP inference: receding-horizon execution with or without vanilla temporal ensembling.
//!
//! At a prediction, slot `i` denoises Gaussian noise (drawn from its own ChaCha8 stream,
//! seeded by the episode seed) under its last `n_obs_steps` observations, giving a window
//! of `horizon` actions whose index `n_obs_steps - 1` is the current step.
//! - Without temporal ensembling the slot queues window indices
//!   `n_obs_steps - 1 .. n_obs_steps - 1 + n_action_steps` and predicts again when the
//!   queue is empty (diffusion_policy's execution).
//! - With temporal ensembling every slot predicts every step; the window's future part
//!   (indices `n_obs_steps - 1 ..`, `horizon - n_obs_steps + 1` steps) goes into a
//!   [`TemporalEnsembler`](crate::common::ensemble::TemporalEnsembler) and the executed action is the average of every prediction
//!   made for the current step (at most `horizon - n_obs_steps + 1` of them), uniform by
//!   default (`ensemble_m = 0`), else weighted `exp(-m * i)` with `i = 0` the oldest.
//!
//! - With `hold_steps = k > 1` (the AWE authors' `multiplier`, [`crate::common::hold`]) a
//!   policy step spans k control steps: the slot decides (predicts or advances its queue /
//!   ensemble) only at the first of them, conditioned on the frames of its decisions, and
//!   commands the chosen action (or the interpolation toward it) for all k.
//!
//! All slots that predict in a step share one batched DDIM pass; a slot's actions depend
//! only on its own seed and observations.

use std::time::Instant;

use candle_core::Tensor;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use segbench_core::{Action, ObsHistory, PlannedTrajectory, Telemetry};

use crate::codec::ENC_DIM;
use crate::common::chunk_exec::{chunk_plan, history_rows_strided, ChunkExecutor};
use crate::common::ensemble::EnsembleWeights;
use crate::common::error::Result;
use crate::common::hold::ActionHold;
use crate::common::random::randn;
use crate::common::slots::{slot_policy, SlotState, Slots};
use crate::dp::config::DpInference;
use crate::dp::{DpModel, POLICY_NAME};

#[derive(Debug)]
struct Slot {
    rng: ChaCha8Rng,
    /// Queued or overlapping predictions.
    exec: ChunkExecutor,
    /// The action being held (`hold_steps > 1`).
    hold: ActionHold,
    /// The window predicted this step, for detailed telemetry.
    plan: Option<PlannedTrajectory>,
    telemetry: Telemetry,
}

impl Slot {
    fn new(seed: u64) -> Self {
        Slot {
            rng: ChaCha8Rng::seed_from_u64(seed),
            exec: ChunkExecutor::new(),
            hold: ActionHold::default(),
            plan: None,
            telemetry: Telemetry::default(),
        }
    }
}

impl SlotState for Slot {
    fn fresh(seed: u64) -> Self {
        Slot::new(seed)
    }
    fn telemetry(&self) -> &Telemetry {
        &self.telemetry
    }
}

/// The Diffusion Policy (implements [`segbench_core::Policy`]).
#[derive(Debug)]
pub struct DpPolicy {
    model: DpModel,
    inference: DpInference,
    slots: Slots<Slot>,
}

impl DpPolicy {
    /// Wraps a trained model with inference settings (validated against the model).
    pub fn new(model: DpModel, inference: DpInference) -> Result<Self> {
        let c = &model.meta.config;
        inference.validate(c.horizon, c.n_obs_steps, c.diffusion.num_train_timesteps)?;
        Ok(DpPolicy {
            model,
            inference,
            slots: Slots::default(),
        })
    }

    /// The inference settings in use.
    pub fn inference(&self) -> &DpInference {
        &self.inference
    }

    /// The model.
    pub fn model(&self) -> &DpModel {
        &self.model
    }

    fn step_batch(&mut self, obs: &[ObsHistory]) -> Result<Vec<Action>> {
        let cfg = &self.model.meta.config;
        let (h, to) = (cfg.horizon, cfg.n_obs_steps);
        let te = self.inference.temporal_ensembling;
        let obs_dim = self.model.model.spec.obs_dim;
        let dev = self.model.model.device().clone();
        let (hold, interp) = (self.inference.hold_steps, self.inference.hold_interpolate);

        let mut predict = Vec::new();
        let mut cond_rows = Vec::new();
        for (i, hist) in obs.iter().enumerate() {
            let slot = &self.slots[i];
            if !slot.hold.pending(hold) && slot.exec.needs_prediction(te) {
                history_rows_strided(hist, to, hold, obs_dim, &mut cond_rows)?;
                predict.push(i);
            }
        }
        let mut sampling_ms = 0.0;
        if !predict.is_empty() {
            let t0 = Instant::now();
            let cond = self.model.model.cond_tensor(&cond_rows)?;
            let mut noise = Vec::with_capacity(predict.len());
            for &i in &predict {
                noise.push(randn(&mut self.slots[i].rng, &[1, h, ENC_DIM], &dev)?);
            }
            let x_init = Tensor::cat(&noise, 0)?;
            let out = self
                .model
                .model
                .sample(&x_init, &cond, self.inference.sampling_steps)?;
            let mut out = out.flatten_all()?.to_vec1::<f32>()?;
            self.model.model.spec.act_norm.unnormalize_slice(&mut out)?;
            sampling_ms = t0.elapsed().as_secs_f64() * 1e3;
            let tdim = h * ENC_DIM;
            let first = (to - 1) * ENC_DIM;
            for (j, &i) in predict.iter().enumerate() {
                let future = &out[j * tdim + first..(j + 1) * tdim];
                if self.slots.detail() {
                    self.slots[i].plan = Some(chunk_plan(future)?);
                }
                self.slots[i]
                    .exec
                    .add(te, future, self.inference.n_action_steps)?;
            }
        }
        let weights = if self.inference.ensemble_m == 0.0 {
            EnsembleWeights::Uniform
        } else {
            EnsembleWeights::Exponential {
                m: self.inference.ensemble_m,
            }
        };
        let mut replanned = vec![false; obs.len()];
        for &i in &predict {
            replanned[i] = true;
        }
        let mut actions = Vec::with_capacity(obs.len());
        for (i, slot) in self.slots.iter_mut().enumerate() {
            let predicted = replanned[i];
            let mut t = Telemetry::default();
            if let Some(a) = slot.hold.next(hold, interp) {
                t.values.insert("replanned".into(), 0.0);
                t.values.insert("held".into(), 1.0);
                slot.telemetry = t;
                actions.push(a);
                continue;
            }
            t.values
                .insert("replanned".into(), f64::from(u8::from(predicted)));
            if predicted {
                t.values.insert("sampling_ms".into(), sampling_ms);
                t.values.insert("batch".into(), predict.len() as f64);
            }
            let a = slot.exec.next_action(te, weights, &mut t)?;
            t.plans.extend(slot.plan.take());
            if hold > 1 {
                t.values.insert("held".into(), 0.0);
            }
            slot.telemetry = t;
            actions.push(slot.hold.start(a, hold, interp));
        }
        Ok(actions)
    }
}

// The history the harness must keep: `n_obs_steps` decision frames, `hold_steps` apart.
slot_policy!(DpPolicy, POLICY_NAME, |p| {
    (p.model.meta.config.n_obs_steps - 1) * p.inference.hold_steps + 1
});

#[cfg(test)]
mod tests {
    use super::*;
    use crate::api::TrainData;
    use crate::codec::{decode, decode_all};
    use crate::dp::{train_dp, DpConfig};
    use crate::samples::testutil;
    use candle_core::Device;
    use segbench_core::Observation;
    use segbench_core::Policy;

    fn model(cfg: &DpConfig) -> DpModel {
        let eps = testutil::episodes();
        train_dp(
            &TrainData {
                episodes: &eps,
                task: "t",
                obs_layout: &testutil::layout(),
                dataset_hash: "h",
                device: &Device::Cpu,
            },
            cfg,
            &mut |_| {},
        )
        .unwrap()
    }

    fn hist(eps: &[crate::samples::TrainEpisode], t: usize) -> ObsHistory {
        ObsHistory {
            frames: eps[1].obs[..=t]
                .iter()
                .cloned()
                .map(Observation::new)
                .collect(),
        }
    }

    #[test]
    fn without_te_executes_window_from_index_to_minus_one() {
        let mut cfg = DpConfig::quick();
        cfg.train_steps = 2;
        cfg.n_obs_steps = 2;
        cfg.horizon = 6;
        cfg.inference.n_action_steps = 3;
        cfg.inference.sampling_steps = 5;
        let m = model(&cfg);
        let eps = testutil::episodes();
        // The expected first plan: the slot's own noise stream, window indices 1..4.
        let mut rng = ChaCha8Rng::seed_from_u64(77);
        let noise = randn(&mut rng, &[1, 6, ENC_DIM], &Device::Cpu).unwrap();
        let frames: Vec<f32> = [0usize, 0]
            .iter()
            .flat_map(|&t| eps[1].obs[t].clone())
            .collect();
        let cond = m.model.cond_tensor(&frames).unwrap();
        let mut out = m
            .model
            .sample(&noise, &cond, 5)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        m.model.spec.act_norm.unnormalize_slice(&mut out).unwrap();
        let want = decode_all(&out[ENC_DIM..4 * ENC_DIM]).unwrap();

        let mut p = DpPolicy::new(m, cfg.inference.clone()).unwrap();
        p.reset(1, 0).unwrap();
        p.reset_slot(0, 77).unwrap();
        let mut replans = Vec::new();
        for t in 0..7 {
            let a = p.act(&[hist(&eps, t)]).unwrap();
            if let Some(w) = want.get(t) {
                assert_eq!(a[0], *w, "step {t}");
            }
            replans.push(p.telemetry()[0].values["replanned"]);
        }
        assert_eq!(replans, vec![1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn hold_commands_each_planned_action_for_hold_steps() {
        let mut cfg = DpConfig::quick();
        cfg.train_steps = 2;
        cfg.horizon = 6;
        cfg.inference.n_action_steps = 3;
        cfg.inference.sampling_steps = 5;
        let eps = testutil::episodes();
        // Training is deterministic: each run gets the same weights.
        let run = |inference: DpInference, steps: usize| {
            let mut p = DpPolicy::new(model(&cfg), inference).unwrap();
            p.reset(1, 5).unwrap();
            (0..steps)
                .map(|t| {
                    let a = p.act(&[hist(&eps, t)]).unwrap()[0];
                    (a, p.telemetry()[0].values["replanned"])
                })
                .collect::<Vec<_>>()
        };
        let plain = run(cfg.inference.clone(), 3);
        let held = DpInference {
            hold_steps: 3,
            ..cfg.inference.clone()
        };
        let got = run(held.clone(), 10);
        for (t, (a, _)) in got.iter().take(9).enumerate() {
            assert_eq!(*a, plain[t / 3].0, "step {t}");
        }
        let replans: Vec<f64> = got.iter().map(|g| g.1).collect();
        assert_eq!(replans, [1.0, 0., 0., 0., 0., 0., 0., 0., 0., 1.0]);
        // The harness keeps n_obs_steps decision frames, hold_steps apart.
        let two = DpInference {
            hold_steps: 4,
            ..cfg.inference.clone()
        };
        let mut two_cfg = cfg.clone();
        two_cfg.n_obs_steps = 2;
        let p = DpPolicy::new(model(&two_cfg), two).unwrap();
        assert_eq!(p.n_obs_steps(), 5);
        // Interpolated: the first hold starts at its target, the second walks from it.
        let interp = run(
            DpInference {
                hold_interpolate: true,
                ..held
            },
            6,
        );
        assert_eq!(interp[0].0, plain[0].0);
        let (a0, a1) = (plain[0].0.pos(), plain[1].0.pos());
        let mid = interp[3].0.pos();
        for k in 0..3 {
            let want = a0[k] + (a1[k] - a0[k]) / 3.0;
            assert!((mid[k] - want).abs() < 1e-5, "{mid:?} vs {want}");
        }
        assert_eq!(interp[5].0.pos(), a1);
        assert_eq!(interp[3].0.gripper(), plain[1].0.gripper());
    }

    #[test]
    fn with_te_replans_every_step_and_averages_uniformly() {
        let mut cfg = DpConfig::quick();
        cfg.train_steps = 2;
        cfg.horizon = 3;
        cfg.inference.n_action_steps = 3;
        cfg.inference.temporal_ensembling = true;
        cfg.inference.sampling_steps = 4;
        let m = model(&cfg);
        let eps = testutil::episodes();
        // Replicate the slot's two predictions to check step 1's uniform average.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut preds = Vec::new();
        for t in 0..2 {
            let noise = randn(&mut rng, &[1, 3, ENC_DIM], &Device::Cpu).unwrap();
            let cond = m.model.cond_tensor(&eps[1].obs[t]).unwrap();
            let mut out = m
                .model
                .sample(&noise, &cond, 4)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            m.model.spec.act_norm.unnormalize_slice(&mut out).unwrap();
            preds.push(out);
        }
        let avg: Vec<f32> = (0..ENC_DIM)
            .map(|d| (0.5 * f64::from(preds[0][ENC_DIM + d]) + 0.5 * f64::from(preds[1][d])) as f32)
            .collect();
        let want = decode(&avg).unwrap();

        let mut p = DpPolicy::new(m, cfg.inference.clone()).unwrap();
        p.reset(1, 3).unwrap();
        let mut counts = Vec::new();
        for t in 0..5 {
            let a = p.act(&[hist(&eps, t)]).unwrap();
            if t == 1 {
                assert_eq!(a[0], want);
            }
            let tel = &p.telemetry()[0].values;
            assert_eq!(tel["replanned"], 1.0);
            counts.push(tel["ensemble_n"]);
        }
        // Every prediction covers horizon - To + 1 = 3 steps.
        assert_eq!(counts, vec![1.0, 2.0, 3.0, 3.0, 3.0]);
        assert!(p.act(&[ObsHistory::default()]).is_err());
        let bad = DpInference {
            n_action_steps: 9,
            ..cfg.inference.clone()
        };
        assert!(DpPolicy::new(model(&cfg), bad).is_err());
    }
}
