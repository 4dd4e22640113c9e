//! Batched evaluation: what lockstep environments buy an evaluation. The same model runs the
//! same held-out episodes through the rollout engine twice, with `n_envs` environments in
//! lockstep (one batched policy call per control step) and with one environment at a time;
//! episodes per second of each, their ratio, and whether every episode came out the same
//! (it must: a slot's actions depend only on its episode seed). It also counts the network
//! products' arithmetic of the one-at-a-time run ([`segbench_policies::nets::flops`]): with
//! the run's sgemm peak that bounds what batching can buy, since a batched run does the same
//! arithmetic and at best at the peak rate (the report's "bound" column). Each run's wall
//! time is split into the policy's `act` calls, the environments' steps and resets (timed by
//! wrappers around both, so the rollout engine is measured unchanged) and the rest (the
//! engine's own bookkeeping): environments step one after another on one core, so their
//! seconds are a floor under any batched run, and the tighter bound counts them.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

use candle_core::Device;
use serde::{Deserialize, Serialize};

use segbench_core::{Action, Env, EnvError, EnvSpec, Expert, ObsHistory, Observation, Step};
use segbench_core::{Policy, PolicyError, Telemetry};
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
    /// Where the batched run's seconds went (absent in reports written before it was split).
    #[serde(default)]
    pub batched_split: Option<RunSplit>,
    /// Where the one-at-a-time run's seconds went.
    #[serde(default)]
    pub single_split: Option<RunSplit>,
}

/// One evaluation run's wall seconds by where they were spent; the rest of the run's wall
/// time is the rollout engine's own work (histories, telemetry counters, records).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSplit {
    /// Inside `Policy::act`.
    pub policy_s: f64,
    /// Inside `Env::step` and `Env::reset`, summed over environments.
    pub env_s: f64,
}

impl RunSplit {
    /// The run's seconds outside the policy and the environments.
    pub fn other_s(&self, wall_s: f64) -> f64 {
        (wall_s - self.policy_s - self.env_s).max(0.0)
    }
}

impl BatchedEvalBench {
    /// The most batching could speed this evaluation up on a machine whose products peak at
    /// `peak_gflops`: the one-at-a-time run's seconds over the seconds its arithmetic takes
    /// at the peak (environment stepping and everything else free).
    pub fn speedup_bound(&self, peak_gflops: f64) -> Option<f64> {
        let g = self.single_gflop.filter(|g| *g > 0.0)?;
        (peak_gflops > 0.0).then(|| self.single_s / (g / peak_gflops))
    }

    /// [`Self::speedup_bound`] with the environments' seconds of the batched run added to
    /// the arithmetic's: the environments step serially on one core whatever the batch, so
    /// a batched run takes at least that long plus its products at the peak.
    pub fn speedup_bound_with_envs(&self, peak_gflops: f64) -> Option<f64> {
        let g = self.single_gflop.filter(|g| *g > 0.0)?;
        let env_s = self.batched_split?.env_s;
        (peak_gflops > 0.0).then(|| self.single_s / (g / peak_gflops + env_s))
    }
}

/// Nanoseconds accumulated by the timing wrappers of one run.
type Clock = Arc<AtomicU64>;

fn add_elapsed(clock: &Clock, since: Instant) {
    let ns = u64::try_from(since.elapsed().as_nanos()).unwrap_or(u64::MAX);
    clock.fetch_add(ns, Ordering::Relaxed);
}

fn seconds(clock: &Clock) -> f64 {
    clock.load(Ordering::Relaxed) as f64 * 1e-9
}

/// An environment whose `step` and `reset` add their time to a shared clock.
struct TimedEnv {
    inner: Box<dyn Env>,
    clock: Clock,
}

impl Env for TimedEnv {
    fn spec(&self) -> &EnvSpec {
        self.inner.spec()
    }
    fn reset(&mut self, seed: u64) -> Result<Observation, EnvError> {
        let t = Instant::now();
        let r = self.inner.reset(seed);
        add_elapsed(&self.clock, t);
        r
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        let t = Instant::now();
        let r = self.inner.step(action);
        add_elapsed(&self.clock, t);
        r
    }
    fn sim_state(&self) -> Vec<f32> {
        self.inner.sim_state()
    }
    fn expert(&self) -> Option<Box<dyn Expert>> {
        self.inner.expert()
    }
    fn set_terminate_on_success(&mut self, terminate: bool) -> bool {
        self.inner.set_terminate_on_success(terminate)
    }
    fn reset_to_state(&mut self, seed: u64, state: &[f64]) -> Result<Observation, EnvError> {
        let t = Instant::now();
        let r = self.inner.reset_to_state(seed, state);
        add_elapsed(&self.clock, t);
        r
    }
    fn env_args(&self) -> serde_json::Value {
        self.inner.env_args()
    }
}

/// A policy whose `act` adds its time to a clock; everything else passes through.
struct TimedPolicy<'a> {
    inner: &'a mut dyn Policy,
    clock: Clock,
}

impl Policy for TimedPolicy<'_> {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn n_obs_steps(&self) -> usize {
        self.inner.n_obs_steps()
    }
    fn reset(&mut self, n_envs: usize, seed: u64) -> Result<(), PolicyError> {
        self.inner.reset(n_envs, seed)
    }
    fn reset_slot(&mut self, slot: usize, seed: u64) -> Result<(), PolicyError> {
        self.inner.reset_slot(slot, seed)
    }
    fn act(&mut self, obs: &[ObsHistory]) -> Result<Vec<Action>, PolicyError> {
        let t = Instant::now();
        let r = self.inner.act(obs);
        add_elapsed(&self.clock, t);
        r
    }
    fn telemetry(&self) -> Vec<Telemetry> {
        self.inner.telemetry()
    }
    fn set_detailed_telemetry(&mut self, on: bool) {
        self.inner.set_detailed_telemetry(on)
    }
    fn info(&self) -> serde_json::Value {
        self.inner.info()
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
    /// Seconds, counted operations, the seconds' split, and each episode's (success, steps).
    type Run = (f64, u64, RunSplit, Vec<(bool, usize)>);
    let run = |n: usize| -> Result<Run, HarnessError> {
        let env_clock = Clock::default();
        let make = || -> Result<Box<dyn Env>, HarnessError> {
            Ok(Box::new(TimedEnv {
                inner: segbench_envs::registry::make(task)?,
                clock: env_clock.clone(),
            }))
        };
        let mut loaded = (entry.load)(weights, &[], &Device::Cpu, &LoadData::default())
            .map_err(|e| policy_err(entry.name, e))?;
        let mut policy = TimedPolicy {
            inner: loaded.as_mut(),
            clock: Clock::default(),
        };
        let cfg = RolloutConfig {
            episodes,
            n_envs: n,
            ..Default::default()
        };
        // The policy runs on this thread (the rollout steps environments on the pool), so
        // this thread's count is the run's arithmetic.
        let f0 = segbench_policies::nets::flops::total();
        let t0 = Instant::now();
        let records = evaluate(&make, &mut policy, &cfg, &mut |_| {})?;
        let s = t0.elapsed().as_secs_f64();
        let flops = segbench_policies::nets::flops::total().wrapping_sub(f0);
        let split = RunSplit {
            policy_s: seconds(&policy.clock),
            env_s: seconds(&env_clock),
        };
        Ok((
            s,
            flops,
            split,
            records.iter().map(|r| (r.success, r.steps)).collect(),
        ))
    };
    let (batched_s, _, batched_split, a) = run(n_envs)?;
    let (single_s, single_flops, single_split, b) = run(1)?;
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
        batched_split: Some(batched_split),
        single_split: Some(single_split),
    })
}
