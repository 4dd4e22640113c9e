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
#[derive(Debug)]
pub struct Slots<S>(Vec<S>);

impl<S> Default for Slots<S> {
    fn default() -> Self {
        Slots(Vec::new())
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
