//! Batched evaluation: what lockstep environments buy an evaluation. The same model runs the
//! same held-out episodes through the rollout engine twice, with `n_envs` environments in
//! lockstep (one batched policy call per control step) and with one environment at a time;
//! episodes per second of each, their ratio, and whether every episode came out the same
//! (it must: a slot's actions depend only on its episode seed). It also counts the network
//! products' arithmetic of the one-at-a-time run ([`segbench_policies::nets::flops`]): with
//! the run's sgemm peak that bounds what batching can buy, since a batched run does the same
//! arithmetic and at best at the peak rate (the report's "bound" column).

use std::time::Instant;

use candle_core::Device;
use serde::{Deserialize, Serialize};

use segbench_policies::api::{LoadData, PolicyEntry};

use crate::error::{policy_err, HarnessError};
use crate::rollout::{evaluate, RolloutConfig};

/// One policy's batched-evaluation measurement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BatchedEvalBench {
    /// Episodes run each way (env seeds 100000 + i).
    pub episodes: usize,
    /// Environments in lockstep in the batched run.
    pub n_envs: usize,
    /// Wall seconds of the batched run.
    pub batched_s: f64,
    /// Wall seconds one environment at a time.
    pub single_s: f64,
    /// `episodes / batched_s`.
    pub batched_episodes_per_s: f64,
    /// `episodes / single_s`.
    pub single_episodes_per_s: f64,
    /// `single_s / batched_s`.
    pub speedup: f64,
    /// Mean episode length (control steps).
    pub mean_steps: f64,
    /// Every episode had the same outcome and length both ways.
    pub identical: bool,
    /// GFLOP of the network products in the one-at-a-time run (absent in reports written
    /// before it was measured).
    #[serde(default)]
    pub single_gflop: Option<f64>,
}

impl BatchedEvalBench {
    /// The most batching could speed this evaluation up on a machine whose products peak at
    /// `peak_gflops`: the one-at-a-time run's seconds over the seconds its arithmetic takes
    /// at the peak (environment stepping and everything else free).
    pub fn speedup_bound(&self, peak_gflops: f64) -> Option<f64> {
        let g = self.single_gflop.filter(|g| *g > 0.0)?;
        (peak_gflops > 0.0).then(|| self.single_s / (g / peak_gflops))
    }
}

/// Runs `episodes` episodes of the checkpoint at `weights` on `task` (its stored inference
/// settings) with `n_envs` environments in lockstep, then one at a time.
pub fn bench_batched_eval(
    entry: &PolicyEntry,
    weights: &std::path::Path,
    task: &str,
    episodes: usize,
    n_envs: usize,
) -> Result<BatchedEvalBench, HarnessError> {
    let make = || -> Result<Box<dyn segbench_core::Env>, HarnessError> {
        Ok(segbench_envs::registry::make(task)?)
    };
    /// Seconds, counted operations, and each episode's (success, steps).
    type Run = (f64, u64, Vec<(bool, usize)>);
    let run = |n: usize| -> Result<Run, HarnessError> {
        let mut policy = (entry.load)(weights, &[], &Device::Cpu, &LoadData::default())
            .map_err(|e| policy_err(entry.name, e))?;
        let cfg = RolloutConfig {
            episodes,
            n_envs: n,
            ..Default::default()
        };
        // The policy runs on this thread (the rollout steps environments on the pool), so
        // this thread's count is the run's arithmetic.
        let f0 = segbench_policies::nets::flops::total();
        let t0 = Instant::now();
        let records = evaluate(&make, policy.as_mut(), &cfg, &mut |_| {})?;
        let s = t0.elapsed().as_secs_f64();
        let flops = segbench_policies::nets::flops::total().wrapping_sub(f0);
        Ok((
            s,
            flops,
            records.iter().map(|r| (r.success, r.steps)).collect(),
        ))
    };
    let (batched_s, _, a) = run(n_envs)?;
    let (single_s, single_flops, b) = run(1)?;
    let mean_steps = a.iter().map(|r| r.1 as f64).sum::<f64>() / a.len().max(1) as f64;
    Ok(BatchedEvalBench {
        episodes,
        n_envs,
        batched_s,
        single_s,
        batched_episodes_per_s: episodes as f64 / batched_s.max(1e-9),
        single_episodes_per_s: episodes as f64 / single_s.max(1e-9),
        speedup: single_s / batched_s.max(1e-9),
        mean_steps,
        identical: a == b,
        single_gflop: Some(single_flops as f64 * 1e-9),
    })
}
