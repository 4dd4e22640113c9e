//! Per-environment state of a batched policy. `Policy::act` takes one observation history per
//! environment; each policy keeps one slot per environment (its RNG, action queue or buffer,
//! last telemetry). This module owns what every policy does the same way with those slots:
//! reset with seed `seed + i` for slot `i` (so a slot's actions do not depend on how many
//! environments share the batch), reset one slot when its episode ends, reject an `act`
//! call before `reset` or with the wrong batch size, and report each slot's telemetry.

use std::ops::{Deref, DerefMut};

use segbench_core::{PolicyError, Telemetry};

/// What a policy's per-environment state provides to [`Slots`].
pub trait SlotState {
    /// A fresh slot for an episode seeded `seed` (policies that draw nothing ignore it).
    fn fresh(seed: u64) -> Self;
    /// What the slot's last `act` did.
    fn telemetry(&self) -> &Telemetry;
}

/// One [`SlotState`] per environment of the batch (empty until reset); derefs to the slice.
/// `detail` is the policy's [`segbench_core::Policy::set_detailed_telemetry`] switch: kept
/// here so that every policy built on slots has it without a field of its own.
#[derive(Debug)]
pub struct Slots<S>(Vec<S>, bool);

impl<S> Default for Slots<S> {
    fn default() -> Self {
        Slots(Vec::new(), false)
    }
}

impl<S> Slots<S> {
    /// Whether the policy should fill telemetry's trajectories and target.
    pub fn detail(&self) -> bool {
        self.1
    }

    /// Sets [`detail`](Self::detail).
    pub fn set_detail(&mut self, on: bool) {
        self.1 = on;
    }
}

impl<S: SlotState> Slots<S> {
    /// `n_envs` fresh slots, slot `i` seeded `seed + i`.
    pub fn reset(&mut self, n_envs: usize, seed: u64) {
        self.0 = (0..n_envs)
            .map(|i| S::fresh(seed.wrapping_add(i as u64)))
            .collect();
    }

    /// Replaces slot `slot` with a fresh one seeded `seed`.
    pub fn reset_slot(&mut self, slot: usize, seed: u64) -> Result<(), PolicyError> {
        let n = self.0.len();
        let s = self.0.get_mut(slot).ok_or(PolicyError::BatchSize {
            expected: n,
            got: slot + 1,
        })?;
        *s = S::fresh(seed);
        Ok(())
    }

    /// Errors unless the slots were reset and `batch` observation histories match them.
    pub fn check_batch(&self, policy: &str, batch: usize) -> Result<(), PolicyError> {
        if self.0.is_empty() {
            return Err(PolicyError::NotReset {
                policy: policy.into(),
            });
        }
        if batch != self.0.len() {
            return Err(PolicyError::BatchSize {
                expected: self.0.len(),
                got: batch,
            });
        }
        Ok(())
    }

    /// Every slot's telemetry of the last `act`, in slot order.
    pub fn telemetry(&self) -> Vec<Telemetry> {
        self.0.iter().map(|s| s.telemetry().clone()).collect()
    }
}

impl<S> Deref for Slots<S> {
    type Target = [S];
    fn deref(&self) -> &[S] {
        &self.0
    }
}

impl<S> DerefMut for Slots<S> {
    fn deref_mut(&mut self) -> &mut [S] {
        &mut self.0
    }
}

/// Implements [`segbench_core::Policy`] for a batched policy type: `$ty` has a field
/// `slots: Slots<_>` and a method `step_batch(&mut self, &[ObsHistory]) -> Result<Vec<Action>>`
/// (this crate's [`Result`](crate::common::error::Result)); `$name` is its registry name
/// and `|$p| $n_obs_steps` reads its observation history length from `$p: &$ty`. Every
/// policy's `reset` / `reset_slot` / batch check / telemetry then goes through [`Slots`],
/// and its errors are wrapped with the policy's name, the same way for all of them.
///
/// A fourth argument `info = |$q| expr` gives [`segbench_core::Policy::info`].
macro_rules! slot_policy {
    ($ty:ty, $name:expr, |$p:ident| $n_obs_steps:expr) => {
        slot_policy!(
            $ty,
            $name,
            |$p| $n_obs_steps,
            info = |_q| serde_json::Value::Null
        );
    };
    ($ty:ty, $name:expr, |$p:ident| $n_obs_steps:expr, info = |$q:ident| $info:expr) => {
        impl segbench_core::Policy for $ty {
            fn info(&self) -> serde_json::Value {
                let $q = self;
                $info
            }

            fn name(&self) -> &str {
                $name
            }

            fn n_obs_steps(&self) -> usize {
                let $p = self;
                $n_obs_steps
            }

            fn reset(
                &mut self,
                n_envs: usize,
                seed: u64,
            ) -> std::result::Result<(), segbench_core::PolicyError> {
                self.slots.reset(n_envs, seed);
                Ok(())
            }

            fn reset_slot(
                &mut self,
                slot: usize,
                seed: u64,
            ) -> std::result::Result<(), segbench_core::PolicyError> {
                self.slots.reset_slot(slot, seed)
            }

            fn act(
                &mut self,
                obs: &[segbench_core::ObsHistory],
            ) -> std::result::Result<Vec<segbench_core::Action>, segbench_core::PolicyError> {
                self.slots.check_batch($name, obs.len())?;
                self.step_batch(obs).map_err(|e| e.into_policy_error($name))
            }

            fn telemetry(&self) -> Vec<segbench_core::Telemetry> {
                self.slots.telemetry()
            }

            fn set_detailed_telemetry(&mut self, on: bool) {
                self.slots.set_detail(on);
            }
        }
    };
}
pub(crate) use slot_policy;
