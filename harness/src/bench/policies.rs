//! Policy performance: training throughput and per-control-step inference latency of
//! every registered policy at the registry's `quick` and `paper` network sizes.
//!
//! Everything runs through the code a real run uses: expert demos of a native task are
//! collected in-process, each policy is trained for a handful of steps through its registry
//! entry (the step times come from its progress reports, one per step), the checkpoint is
//! loaded back through the registry with the inference overrides of each variant the
//! policy's bench hook declares (SegDiff DTE at IS 10 / SS 50 and IS 10 / SS 10, DP with and
//! without temporal ensembling, ACT; one `default` variant for a policy without a hook), and the policy then drives `batch` environments in
//! lockstep on real observations while every `Policy::act` call is timed (wall clock and
//! the thread's CPU time, which other load on a shared machine inflates much less).
//! SegDiff's own telemetry splits each step like the paper's efficiency table
//! (interpolation, inversion, sampling, total). The weights are far from converged; that
//! does not change the compute, and the report records how many DTE rows were really
//! inverted, so a run that never built a buffer is visible. The same loops, minus the
//! policy bookkeeping, run in PyTorch from the spec the policy's hook emits
//! ([`super::reference`]).

use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::Device;
use serde::{Deserialize, Serialize};

use segbench_core::{Env, ObsHistory, ObsLayout, Policy, Telemetry};
use segbench_policies::api::{BenchVariant, PolicyEntry, TrainData, TrainRequest};
use segbench_policies::common::percentile::nearest_rank;
use segbench_policies::cond_model::TrainProgress;
use segbench_policies::nets::flops;
use segbench_policies::registry;
use segbench_policies::samples::TrainEpisode;

use super::batched_eval::{bench_batched_eval, BatchedEvalBench};

use crate::cmd::tasks::run_expert_with;
use crate::error::policy_err;
use crate::error::HarnessError;

/// Network sizes the bench knows (the registry's profiles).
pub const SIZES: &[&str] = &["quick", "paper"];
/// Progress is reported once per training step up to this many steps (the policies report
/// every `max(steps / 50, 1)` steps), so per-step times need at most this many in total.
pub const MAX_TRAIN_STEPS: u64 = 50;
/// Env seed of the first benchmark episode (evaluation seeds, disjoint from demo seeds).
const SEED_BASE: u64 = 100_000;

/// What to measure.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyBenchConfig {
    /// Native task whose expert demos train the policies and whose envs they drive.
    pub task: String,
    /// Successful expert demos to collect (demo seeds 0..).
    pub demos: usize,
    /// Network sizes (`quick`, `paper`).
    pub sizes: Vec<String>,
    /// Policies (registry names; default every registered policy).
    pub policies: Vec<String>,
    /// Environments stepped in lockstep (policy batch sizes).
    pub batches: Vec<usize>,
    /// Control steps run before timing starts.
    pub warmup: usize,
    /// Timing stops once at least this many full-batch predictions were timed and either
    /// `budget_s` passed or `max_iters` control steps were timed.
    pub min_iters: usize,
    /// See `min_iters`.
    pub max_iters: usize,
    /// Seconds of timed control steps per measurement (see `min_iters`).
    pub budget_s: f64,
    /// Training steps run before timing starts (>= 1: the first timed step is measured
    /// from the end of the last warm-up step).
    pub train_warmup: u64,
    /// Training steps timed.
    pub train_steps: u64,
    /// Compute threads (the process's `--threads`; the PyTorch reference uses the same).
    pub threads: usize,
    /// Episodes of the batched-evaluation measurement ([`super::batched_eval`]), each way;
    /// 0 skips it.
    #[serde(default)]
    pub eval_episodes: usize,
    /// Sizes the batched-evaluation measurement runs at (one environment at a time at the
    /// paper size costs minutes per episode).
    #[serde(default)]
    pub eval_sizes: Vec<String>,
}

impl Default for PolicyBenchConfig {
    fn default() -> Self {
        PolicyBenchConfig {
            task: "reach_target".into(),
            demos: 10,
            sizes: SIZES.iter().map(|s| s.to_string()).collect(),
            policies: registry::policy_names()
                .into_iter()
                .map(str::to_string)
                .collect(),
            batches: vec![1, 25],
            warmup: 1,
            min_iters: 2,
            max_iters: 200,
            budget_s: 2.0,
            train_warmup: 1,
            train_steps: 3,
            threads: 1,
            eval_episodes: 25,
            eval_sizes: vec!["quick".into()],
        }
    }
}

fn invalid(what: &str, value: impl ToString, accepted: impl Into<String>) -> HarnessError {
    HarnessError::Invalid {
        what: what.into(),
        value: value.to_string(),
        accepted: accepted.into(),
    }
}

impl PolicyBenchConfig {
    /// Checks every field, naming the bad value.
    pub fn validate(&self) -> Result<(), HarnessError> {
        for s in &self.sizes {
            if !SIZES.contains(&s.as_str()) {
                return Err(invalid("bench size", s, SIZES.join(", ")));
            }
        }
        for p in &self.policies {
            registry::lookup(p).map_err(|e| policy_err(p, e))?;
        }
        if self.sizes.is_empty() || self.policies.is_empty() {
            return Err(invalid(
                "bench sizes / policies",
                "an empty list",
                "at least one of each",
            ));
        }
        if self.batches.is_empty() || self.batches.contains(&0) {
            return Err(invalid(
                "bench batches",
                format!("{:?}", self.batches),
                "a non-empty list of positive batch sizes",
            ));
        }
        if self.demos == 0 {
            return Err(invalid("bench demos", 0, "1 or more"));
        }
        if self.min_iters == 0 || self.max_iters < self.min_iters {
            return Err(invalid(
                "bench min_iters / max_iters",
                format!("{} / {}", self.min_iters, self.max_iters),
                "1 <= min_iters <= max_iters",
            ));
        }
        if !(self.budget_s >= 0.0 && self.budget_s.is_finite()) {
            return Err(invalid(
                "bench budget_s",
                self.budget_s,
                "a finite number >= 0",
            ));
        }
        if self.train_warmup == 0
            || self.train_steps == 0
            || self.train_warmup + self.train_steps > MAX_TRAIN_STEPS
        {
            return Err(invalid(
                "bench train_warmup + train_steps",
                format!("{} + {}", self.train_warmup, self.train_steps),
                format!("train_warmup >= 1, train_steps >= 1, sum <= {MAX_TRAIN_STEPS}"),
            ));
        }
        if self.threads == 0 {
            return Err(invalid("bench threads", 0, "1 or more"));
        }
        if self.eval_episodes > crate::limits::MAX_EPISODES {
            return Err(invalid(
                "bench eval_episodes",
                self.eval_episodes,
                format!("0 ..= {}", crate::limits::MAX_EPISODES),
            ));
        }
        for s in &self.eval_sizes {
            if !SIZES.contains(&s.as_str()) {
                return Err(invalid("bench eval size", s, SIZES.join(", ")));
            }
        }
        Ok(())
    }
}

/// Timing statistics of one measured quantity (milliseconds).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LatencyStats {
    /// Samples.
    pub n: usize,
    /// Mean wall time.
    pub mean_ms: f64,
    /// Median wall time (nearest rank).
    pub p50_ms: f64,
    /// 95th percentile wall time (nearest rank).
    pub p95_ms: f64,
    /// Mean CPU time of the measuring thread.
    pub cpu_mean_ms: f64,
}

impl LatencyStats {
    /// Statistics of paired wall / CPU samples; `None` without samples.
    pub fn from_samples(wall_ms: &[f64], cpu_ms: &[f64]) -> Option<Self> {
        if wall_ms.is_empty() {
            return None;
        }
        let mut sorted = wall_ms.to_vec();
        sorted.sort_by(f64::total_cmp);
        let rank = |p: f64| nearest_rank(&sorted, p).unwrap_or(0.0);
        Some(LatencyStats {
            n: wall_ms.len(),
            mean_ms: mean(wall_ms),
            p50_ms: rank(0.5),
            p95_ms: rank(0.95),
            cpu_mean_ms: mean(cpu_ms),
        })
    }
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        0.0
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// This thread's CPU time in seconds (the compute runs on the calling thread at one
/// compute thread; with more, the other threads' work is not counted).
pub fn thread_cpu_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec and the clock id is a constant.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return f64::NAN;
    }
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

/// What the PyTorch reference must run for an inference variant (declared by the policy).
pub use segbench_policies::api::TorchWorkload as Workload;

/// The variants of `policy` at `size`, in report order: the policy's bench hook, or one
/// `default` variant (stored inference settings, no PyTorch reference) without one.
pub fn variants(policy: &str, size: &str) -> Result<Vec<BenchVariant>, HarnessError> {
    let entry = registry::lookup(policy).map_err(|e| policy_err(policy, e))?;
    match entry.bench {
        Some(h) => (h.variants)(size).map_err(|e| policy_err(policy, e)),
        None => Ok(vec![BenchVariant::new(
            "default",
            "stored inference settings",
            &[],
            None,
        )]),
    }
}

/// Training throughput of one policy at one size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainBench {
    /// Rows per training step (the profile's batch, capped at the number of samples unless
    /// the trainer draws with replacement, as CoA does).
    pub batch: usize,
    /// Training samples built from the demos.
    pub train_samples: usize,
    /// Warm-up steps (not timed).
    pub warmup: u64,
    /// Per-step timing of the timed steps.
    pub step: LatencyStats,
    /// `steps * batch / seconds`.
    pub samples_per_s: f64,
}

/// The paper's efficiency-table split of a SegDiff control step (means, ms).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegDiffSplit {
    /// Resampling the remainder of the executed trajectory to L (all slots).
    pub interp_ms: f64,
    /// DDIM inversion of the buffers (one batch).
    pub inversion_ms: f64,
    /// DDIM sampling of `[tau_rand; tau_prior]` (one batch).
    pub sampling_ms: f64,
    /// The policy's own total of the prediction.
    pub total_ms: f64,
}

/// Inference latency of one variant at one batch size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InferBench {
    /// Variant id.
    pub variant: String,
    /// Variant label.
    pub label: String,
    /// Workload key (joins with the PyTorch results); None for a variant without a PyTorch
    /// workload (no ratio; e.g. CoA's dynamic-length chains).
    pub workload: Option<String>,
    /// Environments in lockstep.
    pub batch: usize,
    /// Every timed `Policy::act` call (one control step of all environments).
    pub control_step: LatencyStats,
    /// Timed calls in which every slot predicted (what the PyTorch reference runs).
    pub prediction: Option<LatencyStats>,
    /// Mean of the policy's network time over those calls (SegDiff inversion + sampling,
    /// DP sampling, ACT forward), the rest of `prediction` being policy bookkeeping.
    pub network_ms: Option<f64>,
    /// SegDiff only: the telemetry split over the full-batch predictions.
    pub split: Option<SegDiffSplit>,
    /// SegDiff only: fraction of predicted rows that had a buffer to invert.
    pub inverted_fraction: Option<f64>,
    /// Mean GFLOP of the networks' products per full-batch prediction (older reports: none).
    #[serde(default)]
    pub gflop_per_step: Option<f64>,
    /// Achieved GFLOP/s (wall) over the full-batch predictions (older reports: none).
    #[serde(default)]
    pub gflops: Option<f64>,
}

/// Everything measured for one policy at one size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaseBench {
    /// `policy/size`.
    pub id: String,
    /// Policy name.
    pub policy: String,
    /// Profile name.
    pub size: String,
    /// Parameter count of the network.
    pub params: usize,
    /// Training throughput.
    pub train: TrainBench,
    /// Inference rows, variant-major then batch.
    pub inference: Vec<InferBench>,
    /// What the PyTorch reference needs to rebuild the same network and loops; `None`
    /// when the policy has no reference.
    pub torch_spec: Option<serde_json::Value>,
    /// Episodes/s with `max(batches)` environments in lockstep against one at a time
    /// (sizes in `eval_sizes` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub batched_eval: Option<BatchedEvalBench>,
}

/// All policy measurements of one run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyBench {
    /// The configuration measured.
    pub config: PolicyBenchConfig,
    /// Resolved task id.
    pub task: String,
    /// Demo episodes used and their total frames.
    pub demo_frames: usize,
    /// One entry per (policy, size), size-major.
    pub cases: Vec<CaseBench>,
    /// Single-thread sgemm GFLOP/s measured at the start of the run ([`super::peak`]; older
    /// reports: none).
    #[serde(default)]
    pub sgemm_peak_gflops: Option<f64>,
}

/// Collects `n` successful expert demos of `task` (seeds 0..), giving up after `2n + 20`.
pub fn collect_demos(
    task: &str,
    n: usize,
) -> Result<(Vec<TrainEpisode>, ObsLayout, String), HarnessError> {
    let mut env = segbench_envs::registry::make(task)?;
    let id = env.spec().id.clone();
    let layout = env.spec().obs_layout.clone();
    let mut out = Vec::with_capacity(n);
    let max_attempts = 2 * n as u64 + 20;
    for seed in 0..max_attempts {
        if out.len() == n {
            break;
        }
        let ep = run_expert_with(env.as_mut(), seed, true)?;
        if ep.success {
            out.push(TrainEpisode {
                obs: ep.obs,
                actions: ep.actions,
            });
        }
    }
    if out.len() < n {
        return Err(invalid(
            &format!("expert of {id}"),
            format!("{} successes in {max_attempts} attempts", out.len()),
            format!("{n} successful demos"),
        ));
    }
    Ok((out, layout, id))
}

/// A progress report's step and the clocks when it arrived.
struct Mark {
    step: u64,
    wall: Instant,
    cpu: f64,
}

impl Mark {
    fn now(p: TrainProgress) -> Self {
        Mark {
            step: p.step,
            wall: Instant::now(),
            cpu: thread_cpu_s(),
        }
    }
}

/// Per-step timing of the steps after `warmup` from per-step progress marks.
fn train_timing(
    marks: &[Mark],
    warmup: u64,
    batch: usize,
    train_samples: usize,
) -> Result<TrainBench, HarnessError> {
    let (mut wall, mut cpu) = (Vec::new(), Vec::new());
    for w in marks.windows(2) {
        if w[1].step > warmup {
            if w[1].step != w[0].step + 1 {
                return Err(invalid(
                    "training progress",
                    format!("reports at steps {} and {}", w[0].step, w[1].step),
                    "one report per step",
                ));
            }
            wall.push((w[1].wall - w[0].wall).as_secs_f64() * 1e3);
            cpu.push((w[1].cpu - w[0].cpu) * 1e3);
        }
    }
    let step = LatencyStats::from_samples(&wall, &cpu)
        .ok_or_else(|| invalid("training progress", "no timed steps", "one report per step"))?;
    let total_s: f64 = wall.iter().sum::<f64>() / 1e3;
    Ok(TrainBench {
        batch,
        train_samples,
        warmup,
        samples_per_s: (wall.len() * batch) as f64 / total_s.max(1e-12),
        step,
    })
}

/// A trained checkpoint ready to be loaded per variant.
struct Trained {
    weights: PathBuf,
    params: usize,
    train: TrainBench,
    torch_spec: Option<serde_json::Value>,
}

/// Trains `policy` at `size` for `warmup + steps` steps through its registry entry (the
/// code `segbench train` runs) and saves it under `dir`.
fn train_policy(
    entry: &PolicyEntry,
    size: &str,
    demos: &[TrainEpisode],
    layout: &ObsLayout,
    task: &str,
    cfg: &PolicyBenchConfig,
    dir: &Path,
) -> Result<Trained, HarnessError> {
    let policy = entry.name;
    let err = |e| policy_err(policy, e);
    let weights = dir.join(format!("{policy}-{size}.safetensors"));
    let mut sets = vec![(
        "train_steps".to_string(),
        (cfg.train_warmup + cfg.train_steps).to_string(),
    )];
    if let Some(h) = entry.bench {
        sets.extend(
            h.train_sets
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_string())),
        );
    }
    let hash = format!("bench:{task}:{}", demos.len());
    let req = TrainRequest {
        data: TrainData {
            episodes: demos,
            task,
            obs_layout: layout,
            dataset_hash: &hash,
            device: &Device::Cpu,
        },
        profile: size,
        config_toml: None,
        sets: &sets,
        seed: 0,
        out: &weights,
    };
    let mut marks = Vec::new();
    let out = (entry.train)(&req, &mut |p| marks.push(Mark::now(p))).map_err(err)?;
    let torch_spec = match entry.bench {
        Some(h) => Some((h.torch_spec)(&weights).map_err(err)?),
        None => None,
    };
    let n = out.train_samples;
    Ok(Trained {
        params: out.params,
        train: train_timing(&marks, cfg.train_warmup, out.batch_size, n)?,
        torch_spec,
        weights,
    })
}

/// What one timed `act` call did, read from the policy's telemetry.
#[derive(Debug, Clone, PartialEq)]
struct StepRecord {
    wall_ms: f64,
    cpu_ms: f64,
    /// Slots that predicted in this call.
    rows: usize,
    /// Of those, slots that had a SegDiff buffer (so were inverted).
    inverted: usize,
    /// Network time of the prediction (policy telemetry), if any.
    network_ms: Option<f64>,
    /// SegDiff split `[interp, inversion, sampling, total]`.
    split: Option<[f64; 4]>,
    /// Floating-point operations of the networks' products in this call
    /// (`segbench_policies::nets::flops`).
    flops: u64,
}

impl StepRecord {
    fn new(wall_ms: f64, cpu_ms: f64, flops: u64, tel: &[Telemetry], batch: usize) -> Self {
        // DP and ACT mark the slots that predicted; SegDiff (n_exec = 1) predicts every
        // slot every step and marks none.
        let marked = tel.iter().any(|t| t.values.contains_key("replanned"));
        let predicted: Vec<&Telemetry> = if marked {
            tel.iter()
                .filter(|t| t.values.get("replanned") == Some(&1.0))
                .collect()
        } else {
            tel.iter().take(batch).collect()
        };
        let inverted = predicted
            .iter()
            .filter(|t| matches!(t.branch.as_deref(), Some(b) if b != "no_buffer"))
            .count();
        let first = predicted.first().map(|t| &t.values);
        let get = |k: &str| first.and_then(|v| v.get(k).copied());
        let split = match (
            get("interp_ms"),
            get("inversion_ms"),
            get("sampling_ms"),
            get("total_ms"),
        ) {
            (Some(a), Some(b), Some(c), Some(d)) => Some([a, b, c, d]),
            _ => None,
        };
        let network_ms = match split {
            Some(s) => Some(s[1] + s[2]),
            None => get("sampling_ms").or_else(|| get("inference_ms")),
        };
        StepRecord {
            wall_ms,
            cpu_ms,
            rows: predicted.len(),
            inverted,
            network_ms,
            split,
            flops,
        }
    }
}

/// The timed steps of one (variant, batch) reduced to report numbers.
struct Summary {
    /// Every timed call.
    all: LatencyStats,
    /// Calls in which every slot predicted.
    prediction: Option<LatencyStats>,
    /// Network time of those calls.
    network_ms: Vec<f64>,
    /// SegDiff splits of those calls.
    splits: Vec<[f64; 4]>,
    /// Share of predicted rows that had a buffer to invert.
    inverted_fraction: f64,
    /// Mean GFLOP and achieved GFLOP/s (wall) of the full-batch predictions, if any.
    arithmetic: Option<(f64, f64)>,
}

fn summarise(records: &[StepRecord], batch: usize) -> Result<Summary, HarnessError> {
    let wall: Vec<f64> = records.iter().map(|r| r.wall_ms).collect();
    let cpu: Vec<f64> = records.iter().map(|r| r.cpu_ms).collect();
    let all = LatencyStats::from_samples(&wall, &cpu)
        .ok_or_else(|| invalid("inference bench", "no timed steps", "1 or more"))?;
    let full: Vec<&StepRecord> = records.iter().filter(|r| r.rows == batch).collect();
    let fw: Vec<f64> = full.iter().map(|r| r.wall_ms).collect();
    let fc: Vec<f64> = full.iter().map(|r| r.cpu_ms).collect();
    let rows: usize = records.iter().map(|r| r.rows).sum();
    let inv: usize = records.iter().map(|r| r.inverted).sum();
    Ok(Summary {
        all,
        prediction: LatencyStats::from_samples(&fw, &fc),
        network_ms: full.iter().filter_map(|r| r.network_ms).collect(),
        splits: full.iter().filter_map(|r| r.split).collect(),
        inverted_fraction: inv as f64 / rows.max(1) as f64,
        arithmetic: (!full.is_empty()).then(|| {
            let gflop: f64 = full.iter().map(|r| r.flops as f64 / 1e9).sum();
            let secs: f64 = full.iter().map(|r| r.wall_ms / 1e3).sum();
            (gflop / full.len() as f64, gflop / secs.max(1e-12))
        }),
    })
}

fn push_frame(h: &mut ObsHistory, obs: segbench_core::Observation, keep: usize) {
    h.frames.push(obs);
    if h.frames.len() > keep {
        let drop = h.frames.len() - keep;
        h.frames.drain(..drop);
    }
}

/// The lockstep loop: warm-up, then timed steps until the stopping rule of
/// [`PolicyBenchConfig::min_iters`] holds (or 10x `max_iters` steps, if full-batch
/// predictions are that rare).
fn run_steps(
    policy: &mut dyn Policy,
    task: &str,
    batch: usize,
    cfg: &PolicyBenchConfig,
) -> Result<Vec<StepRecord>, HarnessError> {
    let mut envs: Vec<Box<dyn Env>> = (0..batch)
        .map(|_| segbench_envs::registry::make(task).map_err(HarnessError::from))
        .collect::<Result<_, _>>()?;
    for env in &mut envs {
        // A lucky early success would reset the slot and time a buffer-less step; episodes
        // run to the horizon instead (where the env supports it), as a policy's compute
        // does not depend on whether the task already succeeded.
        env.set_terminate_on_success(false);
    }
    let keep = policy.n_obs_steps().max(2);
    policy.reset(batch, SEED_BASE)?;
    let mut next_seed = SEED_BASE;
    let mut hist = Vec::with_capacity(batch);
    for (i, env) in envs.iter_mut().enumerate() {
        let obs = env.reset(next_seed)?;
        policy.reset_slot(i, next_seed)?;
        next_seed += 1;
        hist.push(ObsHistory { frames: vec![obs] });
    }
    let mut records = Vec::new();
    let mut step = 0usize;
    let mut timer: Option<Instant> = None;
    loop {
        let (t0, c0, f0) = (Instant::now(), thread_cpu_s(), flops::total());
        let actions = policy.act(&hist)?;
        let (wall_ms, cpu_ms, n_flops) = (
            t0.elapsed().as_secs_f64() * 1e3,
            (thread_cpu_s() - c0) * 1e3,
            flops::total().wrapping_sub(f0),
        );
        if step >= cfg.warmup {
            timer.get_or_insert_with(Instant::now);
            let tel = policy.telemetry();
            records.push(StepRecord::new(wall_ms, cpu_ms, n_flops, &tel, batch));
        }
        step += 1;
        for (i, env) in envs.iter_mut().enumerate() {
            let s = env.step(&actions[i])?;
            if s.terminated || s.truncated {
                let obs = env.reset(next_seed)?;
                policy.reset_slot(i, next_seed)?;
                next_seed += 1;
                hist[i] = ObsHistory { frames: vec![obs] };
            } else {
                push_frame(&mut hist[i], s.obs, keep);
            }
        }
        if let Some(t) = timer {
            let full = records.iter().filter(|r| r.rows == batch).count();
            let enough = full >= cfg.min_iters
                && (t.elapsed().as_secs_f64() >= cfg.budget_s || records.len() >= cfg.max_iters);
            if enough || records.len() >= 10 * cfg.max_iters {
                return Ok(records);
            }
        }
    }
}

/// Removes the checkpoint directory when the bench ends, however it ends.
struct TempDir(PathBuf);

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Runs the whole policy benchmark, logging progress lines through `log` and handing each
/// finished case to `on_case` before the next starts (the CLI runs the PyTorch reference of
/// that case there, so both sides of a ratio are measured minutes apart at most on a
/// machine whose load drifts).
pub fn bench_policies(
    cfg: &PolicyBenchConfig,
    log: &mut dyn FnMut(&str),
    on_case: &mut dyn FnMut(&CaseBench) -> Result<(), HarnessError>,
) -> Result<PolicyBench, HarnessError> {
    cfg.validate()?;
    let peak = super::peak::sgemm_gflops(super::peak::SGEMM_N, 3)?;
    log(&format!(
        "sgemm {n} x {n} peak: {peak:.1} GFLOP/s",
        n = super::peak::SGEMM_N
    ));
    let (demos, layout, task) = collect_demos(&cfg.task, cfg.demos)?;
    let demo_frames = demos.iter().map(|d| d.actions.len()).sum();
    log(&format!(
        "collected {} demos of {task} ({demo_frames} frames)",
        demos.len()
    ));
    let dir = TempDir(std::env::temp_dir().join(format!("segbench-bench-{}", std::process::id())));
    std::fs::create_dir_all(&dir.0).map_err(|source| HarnessError::Io {
        path: dir.0.display().to_string(),
        source,
    })?;
    let mut cases = Vec::new();
    for size in &cfg.sizes {
        for policy in &cfg.policies {
            let id = format!("{policy}/{size}");
            let entry = registry::lookup(policy).map_err(|e| policy_err(policy, e))?;
            let t = train_policy(entry, size, &demos, &layout, &task, cfg, &dir.0)?;
            log(&format!(
                "{id}: {:.2}M params, train b{} {:.1} ms/step ({:.0} samples/s)",
                t.params as f64 / 1e6,
                t.train.batch,
                t.train.step.mean_ms,
                t.train.samples_per_s
            ));
            let mut inference = Vec::new();
            for v in variants(policy, size)? {
                // The training demos, for statistics a variant's inference settings need
                // (SegDiff's delta at another IS / SS).
                let reader = || -> segbench_policies::common::error::Result<Vec<TrainEpisode>> {
                    Ok(demos.clone())
                };
                let data = segbench_policies::api::LoadData {
                    demos: Some(&reader),
                };
                let mut p = (entry.load)(&t.weights, &v.overrides, &Device::Cpu, &data)
                    .map_err(|e| policy_err(policy, e))?;
                for &b in &cfg.batches {
                    let records = run_steps(p.as_mut(), &task, b, cfg)?;
                    let Summary {
                        all,
                        prediction: pred,
                        network_ms: net,
                        splits,
                        inverted_fraction: inv,
                        arithmetic,
                    } = summarise(&records, b)?;
                    let split = (!splits.is_empty()).then(|| {
                        let m = |k: usize| mean(&splits.iter().map(|s| s[k]).collect::<Vec<_>>());
                        SegDiffSplit {
                            interp_ms: m(0),
                            inversion_ms: m(1),
                            sampling_ms: m(2),
                            total_ms: m(3),
                        }
                    });
                    let is_segdiff = matches!(v.workload, Some(Workload::SegdiffDte { .. }));
                    log(&format!(
                        "{id} {} b{b}: {:.2} ms/step mean over {} steps{}",
                        v.name,
                        all.mean_ms,
                        all.n,
                        if is_segdiff {
                            format!(", {:.0}% of rows inverted", 100.0 * inv)
                        } else {
                            String::new()
                        }
                    ));
                    inference.push(InferBench {
                        variant: v.name.clone(),
                        label: v.label.clone(),
                        workload: v.workload.as_ref().map(Workload::key),
                        batch: b,
                        control_step: all,
                        prediction: pred,
                        network_ms: (!net.is_empty()).then(|| mean(&net)),
                        split,
                        inverted_fraction: is_segdiff.then_some(inv),
                        gflop_per_step: arithmetic.map(|a| a.0),
                        gflops: arithmetic.map(|a| a.1),
                    });
                }
            }
            let mut workloads: Vec<Workload> = Vec::new();
            for w in variants(policy, size)?
                .into_iter()
                .filter_map(|v| v.workload)
            {
                if !workloads.contains(&w) {
                    workloads.push(w);
                }
            }
            let workloads: Vec<serde_json::Value> = workloads
                .iter()
                .map(|w| {
                    let mut j = serde_json::to_value(w)
                        .map_err(|e| invalid("bench workload", e, "a serialisable workload"))?;
                    if let Some(o) = j.as_object_mut() {
                        o.insert("key".into(), w.key().into());
                    }
                    Ok(j)
                })
                .collect::<Result<_, HarnessError>>()?;
            let mut spec = t.torch_spec;
            if let Some(o) = spec.as_mut().and_then(|s| s.as_object_mut()) {
                o.insert("id".into(), id.clone().into());
                o.insert("policy".into(), policy.clone().into());
                o.insert("size".into(), size.clone().into());
                o.insert("param_count".into(), t.params.into());
                o.insert("train_batch".into(), t.train.batch.into());
                o.insert("workloads".into(), workloads.into());
            }
            let batched_eval = if cfg.eval_episodes > 0 && cfg.eval_sizes.contains(size) {
                let n = cfg.batches.iter().copied().max().unwrap_or(1);
                let b = bench_batched_eval(entry, &t.weights, &task, cfg.eval_episodes, n)?;
                log(&format!(
                    "{id} eval: {} episodes, {:.2} episodes/s at {n} envs, {:.2} one at a time \
                     ({:.1}x){}",
                    b.episodes,
                    b.batched_episodes_per_s,
                    b.single_episodes_per_s,
                    b.speedup,
                    if b.identical { "" } else { ", episodes DIFFER" }
                ));
                Some(b)
            } else {
                None
            };
            let case = CaseBench {
                id,
                policy: policy.clone(),
                size: size.clone(),
                params: t.params,
                train: t.train,
                inference,
                torch_spec: spec,
                batched_eval,
            };
            on_case(&case)?;
            cases.push(case);
        }
    }
    Ok(PolicyBench {
        config: cfg.clone(),
        task,
        demo_frames,
        cases,
        sgemm_peak_gflops: Some(peak),
    })
}
