//! SegDiff inference: receding-horizon execution with Dynamic Temporal Ensembling.
//!
//! Per environment slot the policy keeps the action buffer `b_t` (normalised, `L x 10`) of
//! the current segment. Each control step (paper, "Dynamic Temporal Ensembling"):
//! 1. if the end effector is within `delta_r` of the buffer's keypose (its last point), the
//!    segment is over: drop the buffer and execute the keypose action itself, held until the
//!    gripper reaches the keypose's command (at most `keypose_hold` steps). The paper leaves
//!    what happens at arrival implicit; executing the keypose is what makes gripper toggles
//!    happen at all, since every prediction executes its first point and a segment's gripper
//!    command changes only at its last one ([`crate::segdiff::keypose_hold`]);
//! 2. DDIM-invert the buffers that need a prior (IS steps, conditioned on the new
//!    observation) in one batch;
//! 3. denoise `[random noise rows; inverted rows]` in one batched pass (SS steps), giving
//!    `tau_rand` and `tau_prior`;
//! 4. combine per slot with Eq. (dte) ([`crate::segdiff::dte::combine`]);
//! 5. execute the first `n_exec` actions and resample the remainder to L as `b_{t+1}`
//!    (cubic / linear translation and slerp, the training interpolation); with
//!    `buffer_update = "time_aware"` cut the trajectory at `n_exec` control steps instead,
//!    by its predicted time-to-go ([`crate::segdiff::time_aware`]).
//!
//! Every predicted step also reports the commanded speed in its segment phase
//! ([`crate::segdiff::speed`]) as telemetry.
//!
//! Slot `i` draws its noise from a ChaCha8 stream seeded by the episode seed, so a slot's
//! actions do not depend on which other slots share the batch.

use std::collections::VecDeque;
use std::time::Instant;

use candle_core::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use segbench_core::traj::resample_actions;
use segbench_core::{Action, ObsHistory, PlannedTrajectory, Telemetry};

use crate::codec::{decode_all, encode_all};
use crate::common::error::{EngineError, Result};
use crate::common::random::randn;
use crate::common::slots::{slot_policy, SlotState, Slots};
use crate::segdiff::config::SegDiffInference;
use crate::segdiff::dte::{combine, Branch};
use crate::segdiff::keypose_hold::{FingerRange, GripperReading, Hold};
use crate::segdiff::model::{SegDiffModel, POLICY_NAME};
use crate::segdiff::recon::InferenceRecon;
use crate::segdiff::speed;
use crate::segdiff::time_aware::{
    advance, duration_estimate, split_time_to_go, with_time_to_go, BufferUpdate,
};

#[derive(Debug)]
struct Slot {
    rng: ChaCha8Rng,
    /// `b_t`, normalised, `L * point_dim` values (the pose encoding, plus the time-to-go
    /// channel with the time-aware update).
    buffer: Option<Vec<f32>>,
    /// Where the end effector was when the current segment started (the speed
    /// diagnostics' phase origin).
    segment_start: Option<[f32; 3]>,
    /// How far the end effector moved since the previous step (the speed diagnostics).
    last_step: Option<f32>,
    /// Keypose (unnormalised) the buffer ends at.
    keypose: Option<Action>,
    /// Actions decided but not yet executed (n_exec > 1).
    queue: VecDeque<Action>,
    /// Keypose being executed after its segment ended.
    hold: Option<Hold>,
    /// End-effector position at the previous step, and how many consecutive steps it has
    /// moved less than [`SETTLE_EPS`] (the settled-arrival rule, `settle_steps`).
    last_eef: Option<[f32; 3]>,
    still_steps: usize,
    /// The action executed at the previous step.
    last_action: Option<Action>,
    telemetry: Telemetry,
}

impl Slot {
    fn new(seed: u64) -> Self {
        Slot {
            rng: ChaCha8Rng::seed_from_u64(seed),
            buffer: None,
            segment_start: None,
            last_step: None,
            keypose: None,
            queue: VecDeque::new(),
            hold: None,
            last_eef: None,
            still_steps: 0,
            last_action: None,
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

/// What step 5 of the module header produces for one slot.
struct NextBuffer {
    /// The chosen trajectory's L poses.
    actions: Vec<Action>,
    /// The actions of the next `n_exec` control steps.
    executed: Vec<Action>,
    /// `b_{t+1}`, normalised.
    next: Vec<f32>,
    /// The predicted remaining duration (time-aware update only).
    duration: Option<f32>,
}

/// An end effector that moved less than this (metres) in a step counts as still (the
/// settled-arrival rule).
const SETTLE_EPS: f32 = 0.001;

fn dist3(a: [f32; 3], b: [f32; 3]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// The arrival rule: the end effector within `delta_r` of the keypose (the paper's), or,
/// with `settle_steps > 0`, the last executed command within `delta_r` of it while the end
/// effector has been still for `settle_steps` steps (see `SegDiffInference::settle_steps`).
fn segment_ended(
    eef: [f32; 3],
    keypose: [f32; 3],
    last_command: Option<[f32; 3]>,
    still_steps: usize,
    delta_r: f32,
    settle_steps: usize,
) -> bool {
    dist3(eef, keypose) <= delta_r
        || (settle_steps > 0
            && still_steps >= settle_steps
            && last_command.is_some_and(|c| dist3(c, keypose) <= delta_r))
}

/// The SegDiff policy (implements [`segbench_core::Policy`]).
#[derive(Debug)]
pub struct SegDiffPolicy {
    model: SegDiffModel,
    inference: SegDiffInference,
    delta: f32,
    slots: Slots<Slot>,
    eef_pos: std::ops::Range<usize>,
    gripper: Option<GripperReading>,
    /// The statistics delta was resolved from (recorded by [`segbench_core::Policy::info`]).
    recon: InferenceRecon,
}

impl SegDiffPolicy {
    /// Wraps a trained model with inference settings (validated against the model).
    pub fn new(model: SegDiffModel, inference: SegDiffInference) -> Result<Self> {
        inference.validate(
            model.meta.config.interp_len,
            model.meta.config.diffusion.num_train_timesteps,
        )?;
        let layout = &model.meta.obs_layout;
        // The sidecar's layout sizes slices below: check it first (a damaged or forged
        // sidecar must fail here, not index out of range or overflow).
        layout.validate().map_err(|e| {
            EngineError::invalid(
                "checkpoint sidecar `meta.obs_layout`",
                e,
                "the layout written at training time",
            )
        })?;
        // Native tasks name proprioception `eef_pos` / `gripper`; robosuite (robomimic keys)
        // `robot0_eef_pos` and two finger positions, which have no 0..1 closure to compare.
        let f = layout
            .field("eef_pos")
            .or_else(|_| layout.field("robot0_eef_pos"))
            .map_err(|e| {
                EngineError::invalid(
                    "observation layout",
                    e,
                    "a layout with eef_pos or robot0_eef_pos",
                )
            })?;
        let eef_pos = f.start..f.start + f.len;
        let norm = &model.model.spec.obs_norm;
        let range = match inference.finger_range {
            Some(r) => Some(FingerRange::from_option(r)?),
            None => model.meta.finger_range,
        };
        let gripper = GripperReading::for_layout(
            layout,
            inference.finger_reading,
            range,
            &norm.input_min,
            &norm.input_max,
        )?;
        let recon = model.recon_in_use();
        let delta = inference.delta.resolve(&recon.stats);
        Ok(SegDiffPolicy {
            model,
            inference,
            delta,
            slots: Slots::default(),
            eef_pos,
            gripper,
            recon,
        })
    }

    /// The resolved threshold delta.
    pub fn delta(&self) -> f32 {
        self.delta
    }

    /// What eval_info.json records about the policy: the threshold (delta, the statistic
    /// it is, the measurement it came from: IS / SS, sample count, where it was read or
    /// measured) and, on robosuite, the finger range the keypose hold reads.
    pub fn policy_info(&self) -> serde_json::Value {
        let mut info = serde_json::json!({
            "delta": self.delta,
            "delta_statistic": self.inference.delta.to_string(),
            "recon": {
                "inversion_steps": self.recon.stats.inversion_steps,
                "sampling_steps": self.recon.stats.sampling_steps,
                "samples": self.recon.stats.n,
                "max": self.recon.stats.max,
                "p99": self.recon.stats.p99,
                "p95": self.recon.stats.p95,
                "source": self.recon.source,
            },
            "inversion_steps": self.inference.inversion_steps,
            "sampling_steps": self.inference.sampling_steps,
        });
        // Only where fingers are read, so native tasks' eval_info.json is unchanged.
        if let Some(GripperReading::Finger { range, .. }) = self.gripper {
            info["finger_reading"] = serde_json::json!({
                "reading": self.inference.finger_reading,
                "open": range.open,
                "closed": range.closed,
            });
        }
        info
    }

    /// The inference settings in use.
    pub fn inference(&self) -> &SegDiffInference {
        &self.inference
    }

    /// The model.
    pub fn model(&self) -> &SegDiffModel {
        &self.model
    }

    /// A normalised trajectory (a buffer or a denoised sample) as actions, and its
    /// predicted remaining duration (control steps) with the time-aware update.
    fn decode_normalized(&self, traj: &[f32]) -> Result<(Vec<Action>, Option<f32>)> {
        let mut t = traj.to_vec();
        self.model.model.spec.act_norm.unnormalize_slice(&mut t)?;
        let (pose, duration) = match self.model.meta.config.buffer_update {
            BufferUpdate::Literal => (t, None),
            BufferUpdate::TimeAware => {
                let (pose, tau) = split_time_to_go(&t);
                (pose, Some(duration_estimate(&tau)))
            }
        };
        let actions = decode_all(&pose)
            .map_err(|e| EngineError::invalid("predicted trajectory", e, "decodable actions"))?;
        Ok((actions, duration))
    }

    /// Step 5 of the module header for a chosen (normalised) trajectory: its actions, the
    /// `n_exec` to execute, the next buffer (normalised) and the predicted duration.
    fn next_buffer(&self, traj: &[f32]) -> Result<NextBuffer> {
        let cfg = &self.model.meta.config;
        let l = cfg.interp_len;
        let (actions, duration) = self.decode_normalized(traj)?;
        let n_exec = self.inference.n_exec.min(actions.len() - 1);
        let bad = |e| EngineError::invalid("buffer resampling", e, "finite actions");
        let (executed, mut next) = match duration {
            None => {
                let rest = &actions[n_exec..];
                let resampled = resample_actions(rest, l, cfg.interpolation).map_err(bad)?;
                (actions[..n_exec].to_vec(), encode_all(&resampled))
            }
            Some(d) => {
                let a = advance(&actions, d, n_exec, cfg.interpolation).map_err(bad)?;
                let next = with_time_to_go(&encode_all(&a.next), a.next_duration);
                (a.executed, next)
            }
        };
        self.model.model.spec.act_norm.normalize_slice(&mut next)?;
        Ok(NextBuffer {
            actions,
            executed,
            next,
            duration,
        })
    }

    /// Has the slot's end effector reached its keypose (segment end)? The paper's rule
    /// (within `delta_r`), or, with `settle_steps`, a settled arm whose command is there.
    fn arrived(&self, slot: &Slot, obs: &[f32]) -> bool {
        let Some(k) = slot.keypose else { return false };
        let p = &obs[self.eef_pos.clone()];
        segment_ended(
            [p[0], p[1], p[2]],
            k.pos(),
            slot.last_action.map(|a| a.pos()),
            slot.still_steps,
            self.inference.delta_r,
            self.inference.settle_steps,
        )
    }

    /// Keypose execution at a segment's end (see the module header, step 1): returns the
    /// keypose to execute this step, if any, updating the slot's hold and buffer.
    fn keypose_step(&mut self, i: usize, obs: &[f32]) -> Option<Action> {
        if let Some(hold) = self.slots[i].hold {
            let next = hold.advance(self.gripper, obs, self.inference.gripper_tolerance);
            self.slots[i].hold = next;
            return next.map(|_| hold.keypose);
        }
        if !self.arrived(&self.slots[i], obs) {
            return None;
        }
        let slot = &mut self.slots[i];
        slot.buffer = None;
        let k = slot.keypose.take()?;
        if self.inference.keypose_hold == 0 {
            return None;
        }
        slot.hold = Some(Hold::new(k, self.inference.keypose_hold - 1));
        Some(k)
    }

    fn step_batch(&mut self, obs: &[ObsHistory]) -> Result<Vec<Action>> {
        let cfg = self.model.meta.config.clone();
        let l = cfg.interp_len;
        let pdim = self.model.model.spec.shape.action_dim;
        let tdim = l * pdim;
        let h = cfg.n_obs_steps;
        let mode = self.inference.mode;
        let dev: Device = self.model.model.device().clone();

        // Which slots predict this step, and their conditions.
        let mut predict = Vec::new();
        let mut cond_rows = Vec::new();
        for (i, hist) in obs.iter().enumerate() {
            let current = hist
                .current()
                .ok_or_else(|| EngineError::invalid("observation history", "empty", "1+ frames"))?;
            let p = &current.state[self.eef_pos.clone()];
            let eef = [p[0], p[1], p[2]];
            let slot = &mut self.slots[i];
            slot.last_step = slot.last_eef.map(|prev| dist3(prev, eef));
            slot.still_steps = match slot.last_eef {
                Some(prev) if dist3(prev, eef) < SETTLE_EPS => slot.still_steps + 1,
                _ => 0,
            };
            slot.last_eef = Some(eef);
            if self.slots[i].queue.is_empty() {
                if let Some(k) = self.keypose_step(i, &current.state) {
                    let slot = &mut self.slots[i];
                    slot.queue.push_back(k);
                    slot.telemetry = Telemetry {
                        branch: Some("keypose".to_string()),
                        target: Some(k),
                        ..Default::default()
                    };
                    continue;
                }
                predict.push(i);
                let frames = hist.last_n(h).map_err(|e| {
                    EngineError::invalid("observation history", e, "at least one frame")
                })?;
                for f in frames {
                    cond_rows.extend_from_slice(&f.state);
                }
            }
        }
        if !predict.is_empty() {
            let t_start = Instant::now();
            let cond_all = self.model.model.cond_tensor(&cond_rows)?;
            // Rows needing tau_rand / tau_prior.
            let mut rand_rows = Vec::new();
            let mut prior_rows = Vec::new();
            for (j, &i) in predict.iter().enumerate() {
                let has_buf = self.slots[i].buffer.is_some();
                if !has_buf || mode.needs_rand_with_buffer() {
                    rand_rows.push(j);
                }
                if has_buf && mode.needs_prior() {
                    prior_rows.push(j);
                }
            }
            // 1. Inversion of the buffers (one batch).
            let t_inv = Instant::now();
            let inverted = if prior_rows.is_empty() {
                None
            } else {
                let mut bufs = Vec::with_capacity(prior_rows.len() * tdim);
                for &j in &prior_rows {
                    bufs.extend_from_slice(self.slots[predict[j]].buffer.as_deref().unwrap_or(&[]));
                }
                let x0 = Tensor::from_vec(bufs, (prior_rows.len(), l, pdim), &dev)?;
                let idx = Tensor::from_vec(
                    prior_rows.iter().map(|&j| j as u32).collect::<Vec<_>>(),
                    prior_rows.len(),
                    &dev,
                )?;
                let c = cond_all.index_select(&idx, 0)?;
                Some(
                    self.model
                        .model
                        .invert(&x0, &c, self.inference.inversion_steps)?,
                )
            };
            let inv_ms = t_inv.elapsed().as_secs_f64() * 1e3;
            // 2. One batched denoising of [noise rows; inverted rows].
            let t_samp = Instant::now();
            let mut parts: Vec<Tensor> = Vec::new();
            let mut row_cond: Vec<u32> = Vec::new();
            if !rand_rows.is_empty() {
                let mut noise = Vec::with_capacity(rand_rows.len());
                for &j in &rand_rows {
                    let slot = &mut self.slots[predict[j]];
                    noise.push(randn(&mut slot.rng, &[1, l, pdim], &dev)?);
                    row_cond.push(j as u32);
                }
                parts.push(Tensor::cat(&noise, 0)?);
            }
            if let Some(inv) = &inverted {
                parts.push(inv.clone());
                row_cond.extend(prior_rows.iter().map(|&j| j as u32));
            }
            let x_init = Tensor::cat(&parts, 0)?;
            let idx = Tensor::from_vec(row_cond.clone(), row_cond.len(), &dev)?;
            let cond = cond_all.index_select(&idx, 0)?;
            let out = self
                .model
                .model
                .sample(&x_init, &cond, self.inference.sampling_steps)?;
            let out = out.flatten_all()?.to_vec1::<f32>()?;
            let samp_ms = t_samp.elapsed().as_secs_f64() * 1e3;
            // 3. Combine and update buffers.
            let mut interp_ms = 0.0;
            let n_rand = rand_rows.len();
            let detail = self.slots.detail();
            for (j, &i) in predict.iter().enumerate() {
                let r = rand_rows
                    .iter()
                    .position(|&x| x == j)
                    .map(|p| &out[p * tdim..(p + 1) * tdim]);
                let p = prior_rows
                    .iter()
                    .position(|&x| x == j)
                    .map(|p| &out[(n_rand + p) * tdim..(n_rand + p + 1) * tdim]);
                let slot_buf = self.slots[i].buffer.clone();
                // Rollout traces (detailed telemetry): every trajectory DTE chose from, in
                // action space, before the buffer is replaced.
                let mut plans = Vec::new();
                if detail {
                    for (name, traj) in [
                        ("tau_rand", r),
                        ("tau_prior", p),
                        ("buffer", slot_buf.as_deref()),
                    ] {
                        if let Some(traj) = traj {
                            plans.push(PlannedTrajectory {
                                name: name.to_string(),
                                actions: self.decode_normalized(traj)?.0,
                            });
                        }
                    }
                }
                let o = combine(
                    mode,
                    self.inference.eta,
                    self.delta,
                    slot_buf.as_deref(),
                    r,
                    p,
                )
                .map_err(|e| EngineError::invalid("DTE inputs", e, "consistent trajectories"))?;
                let t0 = Instant::now();
                let NextBuffer {
                    actions,
                    executed,
                    next,
                    duration,
                } = self.next_buffer(&o.trajectory)?;
                interp_ms += t0.elapsed().as_secs_f64() * 1e3;
                let slot = &mut self.slots[i];
                let keypose = actions.last().copied();
                if o.branch == Branch::NoBuffer || slot.segment_start.is_none() {
                    slot.segment_start = slot.last_eef;
                }
                let mut t = Telemetry {
                    branch: Some(o.branch.name().to_string()),
                    ..Default::default()
                };
                if let (Some(start), Some(k), Some(now), Some(step)) =
                    (slot.segment_start, keypose, slot.last_eef, slot.last_step)
                {
                    let b = speed::bin(speed::phase(start, k.pos(), now));
                    t.values.insert(speed::telemetry_key(b), f64::from(step));
                }
                if let Some(d) = duration {
                    t.values.insert("duration_steps".into(), f64::from(d));
                }
                slot.keypose = keypose;
                slot.buffer = Some(next);
                slot.queue.extend(executed);
                if detail {
                    plans.push(PlannedTrajectory {
                        name: "executed".to_string(),
                        actions: actions.clone(),
                    });
                    t.plans = plans;
                    t.target = actions.last().copied();
                }
                t.values.insert("delta".into(), f64::from(self.delta));
                if let Some(v) = o.d_valid {
                    t.values.insert("d_valid".into(), f64::from(v));
                }
                if let Some(v) = o.d_mode {
                    t.values.insert("d_mode".into(), f64::from(v));
                }
                slot.telemetry = t;
            }
            let total_ms = t_start.elapsed().as_secs_f64() * 1e3;
            for &i in &predict {
                let v = &mut self.slots[i].telemetry.values;
                v.insert("inversion_ms".into(), inv_ms);
                v.insert("sampling_ms".into(), samp_ms);
                v.insert("interp_ms".into(), interp_ms);
                v.insert("total_ms".into(), total_ms);
                v.insert("batch".into(), predict.len() as f64);
            }
        }
        let mut actions = Vec::with_capacity(obs.len());
        for slot in self.slots.iter_mut() {
            let a = slot
                .queue
                .pop_front()
                .ok_or_else(|| EngineError::invalid("action queue", "empty", "a planned action"))?;
            slot.last_action = Some(a);
            actions.push(a);
        }
        Ok(actions)
    }
}

slot_policy!(
    SegDiffPolicy,
    POLICY_NAME,
    |p| p.model.meta.config.n_obs_steps,
    info = |p| p.policy_info()
);

/// Branch names in table order (for counters).
pub fn branch_names() -> Vec<&'static str> {
    Branch::ALL.iter().map(|b| b.name()).collect()
}

#[cfg(test)]
mod tests {
    use super::segment_ended;

    const K: [f32; 3] = [0.2, 0.4, 1.05];
    /// 3.3 cm short of the keypose, as robosuite's OSC settles at Can's carry keypose.
    const SHORT: [f32; 3] = [0.18, 0.38, 1.03];

    #[test]
    fn the_papers_rule_needs_the_end_effector_within_delta_r() {
        assert!(segment_ended([0.2, 0.4, 1.045], K, None, 0, 0.01, 0));
        // A settled arm short of the keypose never arrives under the paper's rule.
        assert!(!segment_ended(SHORT, K, Some(K), 1000, 0.01, 0));
    }

    #[test]
    fn a_settled_arm_arrives_once_its_command_is_at_the_keypose() {
        assert!(segment_ended(SHORT, K, Some(K), 5, 0.01, 5));
        // Not yet still long enough, or still but commanded elsewhere (a new segment's start).
        assert!(!segment_ended(SHORT, K, Some(K), 4, 0.01, 5));
        assert!(!segment_ended(SHORT, K, Some(SHORT), 50, 0.01, 5));
        assert!(!segment_ended(SHORT, K, None, 50, 0.01, 5));
    }
}
