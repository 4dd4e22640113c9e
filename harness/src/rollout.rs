//! The rollout engine: N environments in lockstep, one batched policy call per control step.
//!
//! Episode `i` of an evaluation resets its environment with seed `seed_base + i`
//! (100000 + i by default, disjoint from demo seeds 0..). Episodes are handed to slots in
//! order; a slot that finishes starts the next pending episode, so batches stay full. The
//! policy re-seeds a slot from the episode seed at `reset_slot`, which makes each episode's
//! outcome independent of which slot ran it and of the batch size. Environments step in
//! parallel on the rayon pool (one thread by default: parallelism comes from batching).

use std::time::Instant;

use rayon::prelude::*;
use segbench_core::{Action, Env, EpisodeRecord, ObsHistory, Policy};

use crate::error::HarnessError;
use crate::limits::{range, MAX_ENVS, MAX_EPISODES, MAX_TRACE};
use crate::trace::{TraceStep, TracedEpisode};

/// Settings of one evaluation run.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct RolloutConfig {
    /// Number of episodes to run.
    pub episodes: usize,
    /// Environments stepped in lockstep (the policy batch size).
    pub n_envs: usize,
    /// Env seed of episode 0; episode i uses `seed_base + i`. Default 100000.
    pub seed_base: u64,
    /// Keep at most this many past observations per environment (>= the policy's n_obs_steps).
    pub history: usize,
    /// Trace the first `trace` episodes (`segbench eval --trace N`, `trace = N` in a sweep's
    /// `[eval]`; [`crate::trace`]). Left out of the serialised form when 0, so evaluation
    /// keys of untraced runs are what they were before traces existed; a traced run has its
    /// own key (its output has the traces).
    #[serde(skip_serializing_if = "is_zero")]
    pub trace: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

impl Default for RolloutConfig {
    fn default() -> Self {
        RolloutConfig {
            episodes: 25,
            n_envs: 25,
            seed_base: 100_000,
            history: 2,
            trace: 0,
        }
    }
}

impl RolloutConfig {
    /// Checks the values, naming the bad one.
    pub fn validate(&self) -> Result<(), HarnessError> {
        if !(1..=MAX_EPISODES).contains(&self.episodes) {
            return Err(invalid("episodes", self.episodes, &range(MAX_EPISODES)));
        }
        if !(1..=MAX_ENVS).contains(&self.n_envs) {
            return Err(invalid("n_envs", self.n_envs, &range(MAX_ENVS)));
        }
        if self.trace > self.episodes.min(MAX_TRACE) {
            return Err(invalid(
                "trace",
                self.trace,
                &format!(
                    "0 ..= {} (at most the episodes, {}, and at most {MAX_TRACE})",
                    self.episodes.min(MAX_TRACE),
                    self.episodes
                ),
            ));
        }
        if self.seed_base < 100_000 {
            return Err(invalid(
                "seed_base",
                self.seed_base,
                ">= 100000 (evaluation seeds must not overlap demo seeds)",
            ));
        }
        Ok(())
    }
}

fn invalid(what: &str, value: impl ToString, accepted: &str) -> HarnessError {
    HarnessError::Invalid {
        what: what.to_string(),
        value: value.to_string(),
        accepted: accepted.to_string(),
    }
}

struct Slot {
    env: Box<dyn Env>,
    episode: Option<usize>,
    history: ObsHistory,
    steps: usize,
    ret: f32,
    start: Instant,
    latency_ms: f64,
    counters: std::collections::BTreeMap<String, f64>,
    /// The episode's steps so far, when it is traced.
    trace: Option<Vec<TraceStep>>,
}

/// Runs `cfg.episodes` episodes of `policy` on environments made by `make_env`, calling
/// `on_episode` after each finished episode (for progress bars). Records come back ordered
/// by episode index. Traces (`cfg.trace > 0`) are dropped; [`evaluate_traced`] hands them
/// out.
pub fn evaluate(
    make_env: &dyn Fn() -> Result<Box<dyn Env>, HarnessError>,
    policy: &mut dyn Policy,
    cfg: &RolloutConfig,
    on_episode: &mut dyn FnMut(&EpisodeRecord),
) -> Result<Vec<EpisodeRecord>, HarnessError> {
    evaluate_traced(make_env, policy, cfg, on_episode, &mut |_| Ok(()))
}

/// [`evaluate`], also calling `on_trace` with each of the first `cfg.trace` episodes'
/// traces as it finishes (so at most `n_envs` traces are in memory at once). Tracing turns
/// on the policy's detailed telemetry, which never changes its actions: a traced and an
/// untraced evaluation give the same records (tested).
pub fn evaluate_traced(
    make_env: &dyn Fn() -> Result<Box<dyn Env>, HarnessError>,
    policy: &mut dyn Policy,
    cfg: &RolloutConfig,
    on_episode: &mut dyn FnMut(&EpisodeRecord),
    on_trace: &mut dyn FnMut(TracedEpisode) -> Result<(), HarnessError>,
) -> Result<Vec<EpisodeRecord>, HarnessError> {
    cfg.validate()?;
    policy.set_detailed_telemetry(cfg.trace > 0);
    let n_slots = cfg.n_envs.min(cfg.episodes);
    let keep = cfg.history.max(policy.n_obs_steps()).max(1);
    let mut slots = Vec::with_capacity(n_slots);
    for _ in 0..n_slots {
        slots.push(Slot {
            env: make_env()?,
            episode: None,
            history: ObsHistory::default(),
            steps: 0,
            ret: 0.0,
            start: Instant::now(),
            latency_ms: 0.0,
            counters: Default::default(),
            trace: None,
        });
    }
    policy.reset(n_slots, cfg.seed_base)?;
    let mut next_episode = 0usize;
    let mut records: Vec<Option<EpisodeRecord>> = vec![None; cfg.episodes];

    // Start the first wave.
    for (i, slot) in slots.iter_mut().enumerate() {
        start_episode(slot, i, next_episode, cfg, policy)?;
        next_episode += 1;
    }

    while slots.iter().any(|s| s.episode.is_some()) {
        let histories: Vec<ObsHistory> = slots.iter().map(|s| s.history.clone()).collect();
        let t0 = Instant::now();
        let actions = policy.act(&histories)?;
        let dt_ms = t0.elapsed().as_secs_f64() * 1e3;
        if actions.len() != slots.len() {
            return Err(segbench_core::PolicyError::BatchSize {
                expected: slots.len(),
                got: actions.len(),
            }
            .into());
        }
        let mut telemetry = policy.telemetry();
        let active = slots.iter().filter(|s| s.episode.is_some()).count().max(1);
        // Traced slots keep the observation they acted on (stepping replaces it).
        let acted_on: Vec<Option<Vec<f32>>> = slots
            .iter()
            .map(|s| {
                s.trace
                    .as_ref()
                    .and_then(|_| s.history.current().map(|o| o.state.clone()))
            })
            .collect();
        let results: Vec<Option<Result<segbench_core::Step, segbench_core::EnvError>>> = slots
            .par_iter_mut()
            .zip(actions.par_iter())
            .map(|(slot, a): (&mut Slot, &Action)| slot.episode.map(|_| slot.env.step(a)))
            .collect();
        for (i, res) in results.into_iter().enumerate() {
            let Some(res) = res else { continue };
            let step = res?;
            let slot = &mut slots[i];
            slot.steps += 1;
            slot.ret += step.reward;
            slot.latency_ms += dt_ms / active as f64;
            if let (Some(steps), Some(obs)) = (slot.trace.as_mut(), acted_on[i].clone()) {
                let t = telemetry.get_mut(i).map(std::mem::take).unwrap_or_default();
                steps.push(TraceStep {
                    t: slot.steps - 1,
                    obs,
                    action: actions[i],
                    reward: step.reward,
                    branch: t.branch.clone(),
                    values: t.values.clone(),
                    plans: t.plans,
                    target: t.target,
                    latency_ms: dt_ms / active as f64,
                });
                telemetry[i] = segbench_core::Telemetry {
                    values: t.values,
                    branch: t.branch,
                    ..Default::default()
                };
            }
            if let Some(t) = telemetry.get(i) {
                if let Some(b) = &t.branch {
                    *slot.counters.entry(format!("branch.{b}")).or_default() += 1.0;
                }
                for (k, v) in &t.values {
                    if v.is_finite() {
                        *slot.counters.entry(format!("sum.{k}")).or_default() += v;
                        *slot.counters.entry(format!("n.{k}")).or_default() += 1.0;
                    }
                }
            }
            push_history(&mut slot.history, step.obs.clone(), keep);
            if step.terminated || step.truncated {
                let ep = slot.episode.take().expect("active slot has an episode");
                let rec = EpisodeRecord {
                    seed: cfg.seed_base + ep as u64,
                    success: step.success,
                    steps: slot.steps,
                    episode_return: slot.ret,
                    wall_s: slot.start.elapsed().as_secs_f64(),
                    mean_latency_ms: slot.latency_ms / slot.steps.max(1) as f64,
                    counters: std::mem::take(&mut slot.counters),
                };
                on_episode(&rec);
                if let Some(steps) = slot.trace.take() {
                    on_trace(TracedEpisode {
                        episode: ep,
                        seed: rec.seed,
                        success: rec.success,
                        steps,
                    })?;
                }
                records[ep] = Some(rec);
                if next_episode < cfg.episodes {
                    start_episode(slot, i, next_episode, cfg, policy)?;
                    next_episode += 1;
                }
            }
        }
    }
    Ok(records.into_iter().flatten().collect())
}

fn start_episode(
    slot: &mut Slot,
    slot_index: usize,
    episode: usize,
    cfg: &RolloutConfig,
    policy: &mut dyn Policy,
) -> Result<(), HarnessError> {
    let seed = cfg.seed_base + episode as u64;
    let obs = slot.env.reset(seed)?;
    policy.reset_slot(slot_index, seed)?;
    slot.episode = Some(episode);
    slot.history = ObsHistory { frames: vec![obs] };
    slot.steps = 0;
    slot.ret = 0.0;
    slot.latency_ms = 0.0;
    slot.start = Instant::now();
    slot.counters.clear();
    slot.trace = (episode < cfg.trace).then(Vec::new);
    Ok(())
}

fn push_history(h: &mut ObsHistory, obs: segbench_core::Observation, keep: usize) {
    h.frames.push(obs);
    if h.frames.len() > keep {
        let drop = h.frames.len() - keep;
        h.frames.drain(..drop);
    }
}

/// Fraction of successful episodes.
pub fn success_rate(records: &[EpisodeRecord]) -> f64 {
    if records.is_empty() {
        return 0.0;
    }
    records.iter().filter(|r| r.success).count() as f64 / records.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_out_of_range_name_the_bound() {
        let base = RolloutConfig::default();
        let err = |c: RolloutConfig| c.validate().unwrap_err().to_string();
        let e = err(RolloutConfig {
            episodes: 1_000_000_000_000,
            ..base.clone()
        });
        assert!(e.contains("episodes") && e.contains("1 ..= 100000"), "{e}");
        let e = err(RolloutConfig {
            n_envs: MAX_ENVS + 1,
            ..base.clone()
        });
        assert!(e.contains("n_envs") && e.contains("1 ..= 1024"), "{e}");
        let e = err(RolloutConfig {
            episodes: 10,
            trace: 11,
            ..base.clone()
        });
        assert!(e.contains("trace") && e.contains("0 ..= 10"), "{e}");
        RolloutConfig {
            episodes: MAX_EPISODES,
            n_envs: MAX_ENVS,
            trace: MAX_TRACE,
            ..base
        }
        .validate()
        .unwrap();
    }
}
