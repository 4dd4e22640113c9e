//! Sampling fit: how close a generative policy's own samples come to its training targets.
//!
//! The reconstruction statistics behind SegDiff's delta measure a round trip (invert a
//! target, sample it back), which a model can pass while its samples from fresh noise still
//! miss the demonstrated keypose. The fit probe measures the second thing: for each of a
//! strided subset of the samples a policy builds from demonstrations, draw one sample from
//! seeded noise under the sample's own observation and compare it with the target in
//! physical units (end-effector millimetres, gripper command, control steps). Issue 15's
//! L study uses it to test whether long L loses because the sampled keyposes are worse.
//! A policy offers it through [`crate::api::PolicyEntry::fit`]; this module holds the
//! request and the typed report (`fit_info.json`).

use serde::{Deserialize, Serialize};

use crate::common::percentile::nearest_rank;

/// `format` of a fit report (2: SegDiff gained `duration_bias_steps`); reports of another
/// format are measured again by `fit --sweep`.
pub const FIT_FORMAT: &str = "segbench.fit/2";

/// What to measure.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitRequest {
    /// Measure at most this many samples (evenly strided, deterministic); 0 = every sample.
    pub max_samples: usize,
    /// Denoising steps per sample; `None`: the model's stored inference setting.
    pub sampling_steps: Option<usize>,
    /// Seed of the noise (one ChaCha8 stream over the measured samples, in order).
    pub seed: u64,
    /// Rows per batched network call (a performance knob: each sample's noise does not
    /// depend on it, so the results change only by the products' float rounding).
    pub batch_size: usize,
}

impl Default for FitRequest {
    fn default() -> Self {
        FitRequest {
            max_samples: 0,
            sampling_steps: None,
            seed: 0,
            batch_size: 256,
        }
    }
}

/// Summary of one error over the measured samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitMetric {
    /// Short id (`keypose_pos_mm`, ...).
    pub name: String,
    /// What it measures, with its unit.
    pub what: String,
    /// Samples it was measured on.
    pub n: usize,
    /// Mean.
    pub mean: f64,
    /// Median (nearest rank).
    pub p50: f64,
    /// 95th percentile (nearest rank).
    pub p95: f64,
    /// Maximum.
    pub max: f64,
}

impl FitMetric {
    /// Summarises `values` (non-finite values are dropped and so not counted in `n`; with
    /// none left every statistic is 0 and `n` says so, since JSON has no NaN).
    pub fn of(name: &str, what: &str, values: &[f64]) -> Self {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        v.sort_by(|a, b| a.total_cmp(b));
        let rank = |p: f64| nearest_rank(&v, p).unwrap_or(0.0);
        FitMetric {
            name: name.into(),
            what: what.into(),
            n: v.len(),
            mean: if v.is_empty() {
                0.0
            } else {
                v.iter().sum::<f64>() / v.len() as f64
            },
            p50: rank(0.5),
            p95: rank(0.95),
            max: v.last().copied().unwrap_or(0.0),
        }
    }
}

/// A measured fit (`fit_info.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitReport {
    /// Always [`FIT_FORMAT`].
    pub format: String,
    /// Policy registry name.
    pub policy: String,
    /// Samples the demonstrations give under the model's config.
    pub samples_total: usize,
    /// Samples measured.
    pub samples: usize,
    /// Denoising steps used.
    pub sampling_steps: usize,
    /// Noise seed.
    pub seed: u64,
    /// The errors, in the policy's order.
    pub metrics: Vec<FitMetric>,
}

impl FitReport {
    /// The metric called `name`.
    pub fn metric(&self, name: &str) -> Option<&FitMetric> {
        self.metrics.iter().find(|m| m.name == name)
    }
}

/// The strided sample indices a request measures out of `n`.
pub fn strided(n: usize, max_samples: usize) -> Vec<usize> {
    let take = if max_samples == 0 {
        n
    } else {
        max_samples.min(n)
    };
    (0..take).map(|j| j * n / take).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metric_summary_uses_nearest_rank_and_drops_non_finite_values() {
        let v: Vec<f64> = (1..=20).map(f64::from).chain([f64::NAN]).collect();
        let m = FitMetric::of("x", "x", &v);
        assert_eq!(m.n, 20);
        assert_eq!(m.mean, 10.5);
        assert_eq!(m.p50, 10.0);
        assert_eq!(m.p95, 19.0);
        assert_eq!(m.max, 20.0);
        let empty = FitMetric::of("e", "e", &[f64::INFINITY]);
        assert_eq!((empty.n, empty.mean, empty.max), (0, 0.0, 0.0));
    }

    #[test]
    fn strided_subset_is_even_and_capped() {
        assert_eq!(strided(10, 0), (0..10).collect::<Vec<_>>());
        assert_eq!(strided(10, 4), vec![0, 2, 5, 7]);
        assert_eq!(strided(3, 8), vec![0, 1, 2]);
    }
}
