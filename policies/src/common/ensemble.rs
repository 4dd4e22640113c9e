//! Temporal ensembling of overlapping action-chunk predictions, shared by DP and ACT.
//!
//! A policy that re-plans every step predicts, at step `s`, actions for steps
//! `s, s + 1, ..., s + F - 1`. The ensembler keeps, for every future step, the predictions
//! made for it in the order they were made (oldest first) and, when the step comes,
//! returns their weighted average:
//! - [`EnsembleWeights::Uniform`]: every prediction weighs `1 / n` (the paper's "vanilla
//!   temporal ensembling" of its DP w/ TE rows);
//! - [`EnsembleWeights::Exponential`]: ACT's rule `w_i = exp(-m * i)`, `i = 0` the oldest
//!   prediction, normalised to sum 1 (ACT's reference uses m = 0.01, which favours older
//!   predictions slightly and so smooths the motion); `m = 0` is uniform and a negative m
//!   favours the newest predictions instead.
//!
//! Averages are taken over the encoded action rows (position, rot6d, gripper); the caller
//! decodes (Gram-Schmidt re-orthonormalises the averaged rotation). Summation runs oldest
//! first in f64, so results do not depend on anything but the slot's own predictions.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

/// How overlapping predictions for one step are weighted.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EnsembleWeights {
    /// Equal weights.
    Uniform,
    /// `w_i = exp(-m * i)`, `i = 0` the oldest prediction.
    Exponential {
        /// Decay rate m per prediction age rank.
        m: f64,
    },
}

impl EnsembleWeights {
    /// Normalised weights for `n` predictions, oldest first.
    pub fn weights(&self, n: usize) -> Vec<f64> {
        let raw: Vec<f64> = match *self {
            EnsembleWeights::Uniform => vec![1.0; n],
            EnsembleWeights::Exponential { m } => {
                // Shift the exponents so the largest is 0: any finite m (negative m favours
                // the newest predictions) stays finite for any n.
                let top = if m >= 0.0 {
                    0.0
                } else {
                    -m * n.saturating_sub(1) as f64
                };
                (0..n).map(|i| (-m * i as f64 - top).exp()).collect()
            }
        };
        let sum: f64 = raw.iter().sum();
        raw.into_iter().map(|w| w / sum).collect()
    }
}

/// Per-slot store of predictions for the current and future steps.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TemporalEnsembler {
    dim: usize,
    /// `pending[k]`: rows predicted for step `now + k`, oldest first.
    pending: VecDeque<Vec<Vec<f32>>>,
}

impl TemporalEnsembler {
    /// An empty ensembler over rows of `dim` values.
    pub fn new(dim: usize) -> Self {
        TemporalEnsembler {
            dim,
            pending: VecDeque::new(),
        }
    }

    /// Adds a prediction: `rows` is a flat buffer whose k-th row of `dim` values is for
    /// step `now + k`.
    pub fn add(&mut self, rows: &[f32]) {
        for (k, row) in rows.chunks_exact(self.dim).enumerate() {
            if self.pending.len() <= k {
                self.pending.push_back(Vec::new());
            }
            self.pending[k].push(row.to_vec());
        }
    }

    /// Predictions held for the current step.
    pub fn count_now(&self) -> usize {
        self.pending.front().map_or(0, Vec::len)
    }

    /// The weighted average for the current step, advancing to the next step; `None` when
    /// nothing was predicted for it.
    pub fn pop(&mut self, weights: EnsembleWeights) -> Option<Vec<f32>> {
        let rows = self.pending.pop_front()?;
        if rows.is_empty() {
            return None;
        }
        let w = weights.weights(rows.len());
        let mut acc = vec![0f64; self.dim];
        for (row, wi) in rows.iter().zip(&w) {
            for (a, &v) in acc.iter_mut().zip(row) {
                *a += wi * f64::from(v);
            }
        }
        Some(acc.into_iter().map(|v| v as f32).collect())
    }

    /// Forgets everything (episode start).
    pub fn clear(&mut self) {
        self.pending.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_are_normalised_oldest_first() {
        let u = EnsembleWeights::Uniform.weights(4);
        assert!(u.iter().all(|&w| (w - 0.25).abs() < 1e-12));
        let e = EnsembleWeights::Exponential { m: 0.01 }.weights(3);
        let z = 1.0 + (-0.01f64).exp() + (-0.02f64).exp();
        assert!((e[0] - 1.0 / z).abs() < 1e-12);
        assert!((e[2] - (-0.02f64).exp() / z).abs() < 1e-12);
        assert!(e[0] > e[1] && e[1] > e[2]);
        let big = EnsembleWeights::Exponential { m: 1.0 }.weights(2);
        assert!((big[0] - 1.0 / (1.0 + (-1.0f64).exp())).abs() < 1e-12);
        // Negative m favours the newest; extreme rates stay finite.
        let neg = EnsembleWeights::Exponential { m: -1.0 }.weights(2);
        assert!((neg[1] - big[0]).abs() < 1e-12);
        let far = EnsembleWeights::Exponential { m: -1000.0 }.weights(30);
        assert!((far[29] - 1.0).abs() < 1e-12 && far[0] == 0.0);
        let zero = EnsembleWeights::Exponential { m: 0.0 }.weights(4);
        assert_eq!(zero, u);
    }

    #[test]
    fn averages_overlapping_predictions() {
        let mut e = TemporalEnsembler::new(1);
        // Step 0 predicts steps 0..3 as 0, 1, 2.
        e.add(&[0.0, 1.0, 2.0]);
        assert_eq!(e.count_now(), 1);
        assert_eq!(e.pop(EnsembleWeights::Uniform), Some(vec![0.0]));
        // Step 1 predicts steps 1..4 as 10, 11, 12: step 1 averages 1 and 10.
        e.add(&[10.0, 11.0, 12.0]);
        assert_eq!(e.count_now(), 2);
        assert_eq!(e.pop(EnsembleWeights::Uniform), Some(vec![5.5]));
        // Step 2 with exponential weights: rows 2 (oldest), 11, and the new 20.
        e.add(&[20.0]);
        let w = EnsembleWeights::Exponential { m: 0.5 }.weights(3);
        let want = (w[0] * 2.0 + w[1] * 11.0 + w[2] * 20.0) as f32;
        assert_eq!(
            e.pop(EnsembleWeights::Exponential { m: 0.5 }),
            Some(vec![want])
        );
        // Step 3 only has the second prediction's last row.
        assert_eq!(e.pop(EnsembleWeights::Uniform), Some(vec![12.0]));
        assert_eq!(e.pop(EnsembleWeights::Uniform), None);
        e.add(&[1.0]);
        e.clear();
        assert_eq!(e.count_now(), 0);
    }
}
