//! `segbench replay` and the sweep's replay gate: a dataset's actions replayed open loop in
//! the task's env must still reproduce its demos.
//!
//! A demo file is only as good as the simulator it is replayed in: a robosuite or MuJoCo
//! version with another contact model or controller makes the recorded actions miss, and a
//! policy trained on them then learns motions that no longer succeed (other harnesses lost
//! half their published Square numbers this way). So before training, every demo starts
//! where it started when recorded (its env seed from `env_args.demo_seeds`, or, for files
//! without seeds such as robomimic's human datasets, its first recorded MuJoCo state) and
//! its actions run open loop; the demo passes when the env's success check holds at any
//! step. A file passes the gate when at least `min_success` of its demos pass. The report
//! also gives the largest difference between the env's start observation and the file's,
//! which is where a version drift shows first.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use segbench_data::Dataset;
use segbench_envs::registry;

use crate::cmd::train::{dataset_task, load_episodes};
use crate::error::HarnessError;
use crate::limits::MAX_DEMOS;

/// The gate's default: the share of demos whose replay must succeed.
pub const DEFAULT_MIN_SUCCESS: f64 = 0.95;

/// How many failing demos a report and an error name.
const NAMED_FAILURES: usize = 5;

/// What to replay.
#[derive(Debug, Clone)]
pub struct ReplayJob {
    /// Demo file (segbench's own or a robomimic low-dim file).
    pub dataset: PathBuf,
    /// Task to replay in (default: the one the file records).
    pub task: Option<String>,
    /// Only the first N demos (a sweep replays the demos its trainings use).
    pub max_demos: Option<usize>,
    /// The gate: the share of demos that must succeed, in `[0, 1]`.
    pub min_success: f64,
}

/// How each demo's episode was started.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReplayStart {
    /// `reset(seed)` with the seed the file records for the demo.
    Seed,
    /// A reset, then the demo's first recorded simulator state.
    State,
}

/// One demo whose replay did not succeed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplayFailure {
    /// Demo group name (`demo_3`).
    pub demo: String,
    /// Its env seed, when the file records one.
    pub seed: Option<u64>,
    /// Steps replayed before the episode ended or the actions ran out.
    pub steps: usize,
}

/// The result of replaying one file (`data/<key>.replay.json` in a sweep).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplayReport {
    /// The file replayed.
    pub dataset: String,
    /// The task it was replayed in.
    pub task: String,
    /// The simulator version the file was recorded with (`env_args.env_version`), if any.
    pub recorded_env_version: Option<String>,
    /// Demos replayed.
    pub demos: usize,
    /// Demos whose replay succeeded.
    pub succeeded: usize,
    /// `succeeded / demos`.
    pub success_rate: f64,
    /// How episodes were started.
    pub start: ReplayStart,
    /// Largest absolute difference between the env's start observation and the file's first
    /// observation, over all demos and values.
    pub max_start_obs_diff: f32,
    /// The first failing demos (at most five).
    pub failures: Vec<ReplayFailure>,
    /// The gate applied.
    pub min_success: f64,
    /// Whether `success_rate >= min_success`.
    pub passed: bool,
    /// Wall time of the replay (s).
    pub wall_s: f64,
}

impl ReplayReport {
    /// The gate as an error naming the file, the rate, and the first failing demos.
    pub fn check(&self) -> Result<(), HarnessError> {
        if self.passed {
            return Ok(());
        }
        let named: Vec<String> = self
            .failures
            .iter()
            .map(|f| match f.seed {
                Some(s) => format!("{} (seed {s})", f.demo),
                None => f.demo.clone(),
            })
            .collect();
        Err(HarnessError::Invalid {
            what: format!("dataset {} (replay gate)", self.dataset),
            value: format!(
                "its actions replayed open loop in {} succeed on {} of {} demos ({:.1}%); failing: {}",
                self.task,
                self.succeeded,
                self.demos,
                100.0 * self.success_rate,
                named.join(", ")
            ),
            accepted: format!(
                "at least {:.0}% of demos reproduced (recorded with {}; a simulator or controller \
                 version other than the recording's changes what the actions do; `segbench replay \
                 --dataset FILE` shows the details, and a sweep's `replay_min_success = 0` turns \
                 the gate off)",
                100.0 * self.min_success,
                self.recorded_env_version.as_deref().unwrap_or("an unrecorded version")
            ),
        })
    }
}

/// The seeds a file records for its demos: `env_args.demo_seeds`, or
/// `env_args.env_kwargs.demo_seeds` in files written before the robomimic metadata.
fn demo_seeds(ds: &Dataset) -> Option<Vec<u64>> {
    let v = ds
        .env_args
        .get("demo_seeds")
        .or_else(|| ds.env_args.get("env_kwargs")?.get("demo_seeds"))?;
    v.as_array()?.iter().map(|s| s.as_u64()).collect()
}

/// Checks the gate value before any compute.
pub fn check_min_success(what: &str, v: f64) -> Result<(), HarnessError> {
    if (0.0..=1.0).contains(&v) {
        Ok(())
    } else {
        Err(HarnessError::Invalid {
            what: what.into(),
            value: v.to_string(),
            accepted: "a share in [0, 1] (0 turns the gate off)".into(),
        })
    }
}

/// Replays the file's demos; the gate's verdict is in the report ([`ReplayReport::check`]).
pub fn replay(job: &ReplayJob) -> Result<ReplayReport, HarnessError> {
    check_min_success("replay min_success", job.min_success)?;
    if let Some(n) = job.max_demos {
        if !(1..=MAX_DEMOS).contains(&n) {
            return Err(HarnessError::Invalid {
                what: "max_demos".into(),
                value: n.to_string(),
                accepted: crate::limits::range(MAX_DEMOS),
            });
        }
    }
    let t0 = Instant::now();
    let (_, ds, _) = load_episodes(&job.dataset, job.max_demos)?;
    let n = job.max_demos.unwrap_or(ds.demos.len());
    let task = match (&job.task, dataset_task(&ds)) {
        (Some(t), _) => t.clone(),
        (None, Some(t)) => t,
        (None, None) => {
            return Err(HarnessError::Invalid {
                what: format!("dataset {}", job.dataset.display()),
                value: "no task recorded (env_args has neither segbench_id nor env_name)".into(),
                accepted: "a file written by segbench or robomimic, or --task".into(),
            })
        }
    };
    let mut env = registry::make(&task)?;
    let task = env.spec().id.clone();
    if ds.layout != env.spec().obs_layout {
        return Err(HarnessError::Invalid {
            what: format!("dataset {}", job.dataset.display()),
            value: format!("observation layout {:?}", ds.layout),
            accepted: format!("{task}'s layout {:?}", env.spec().obs_layout),
        });
    }
    let seeds = demo_seeds(&ds).filter(|s| s.len() >= ds.demos.len());
    let start = if seeds.is_some() {
        ReplayStart::Seed
    } else if ds.demos[..n]
        .iter()
        .all(|d| !d.states.is_empty() && !d.states[0].is_empty())
    {
        ReplayStart::State
    } else {
        return Err(HarnessError::Invalid {
            what: format!("dataset {}", job.dataset.display()),
            value: "neither demo seeds (env_args.demo_seeds) nor simulator states".into(),
            accepted: "a file that records where each demo started".into(),
        });
    };
    env.set_terminate_on_success(true);
    let mut succeeded = 0usize;
    let mut failures = Vec::new();
    let mut max_diff = 0.0f32;
    for (i, demo) in ds.demos[..n].iter().enumerate() {
        let seed = seeds.as_ref().map(|s| s[i]);
        let obs = match seed {
            Some(s) => env.reset(s)?,
            None => env.reset_to_state(0, &demo.states[0])?,
        };
        if let Some(first) = demo.obs.first() {
            let d = obs
                .state
                .iter()
                .zip(&first.state)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            max_diff = max_diff.max(d);
        }
        let mut success = false;
        let mut steps = 0usize;
        for a in &demo.actions {
            let step = env.step(a)?;
            steps += 1;
            if step.success {
                success = true;
            }
            if step.terminated || step.truncated {
                break;
            }
        }
        if success {
            succeeded += 1;
        } else if failures.len() < NAMED_FAILURES {
            failures.push(ReplayFailure {
                demo: ds.demo_names[i].clone(),
                seed,
                steps,
            });
        }
    }
    let success_rate = if n == 0 {
        0.0
    } else {
        succeeded as f64 / n as f64
    };
    Ok(ReplayReport {
        dataset: job.dataset.display().to_string(),
        task,
        recorded_env_version: ds
            .env_args
            .get("env_version")
            .and_then(|v| v.as_str())
            .map(str::to_string),
        demos: n,
        succeeded,
        success_rate,
        start,
        max_start_obs_diff: max_diff,
        failures,
        min_success: job.min_success,
        passed: success_rate >= job.min_success,
        wall_s: t0.elapsed().as_secs_f64(),
    })
}

/// `segbench replay --dataset F`: prints the report (and writes it with `--out`); fails
/// when the gate fails.
pub fn run(job: &ReplayJob, out: Option<&Path>) -> Result<(), HarnessError> {
    if let Some(p) = out {
        crate::atomic::check_output(p, "--out")?;
        if p.canonicalize().ok() == job.dataset.canonicalize().ok() && p.exists() {
            return Err(HarnessError::Invalid {
                what: "--out".into(),
                value: p.display().to_string(),
                accepted: "a path other than the dataset's".into(),
            });
        }
    }
    let r = replay(job)?;
    println!(
        "replayed {} demos of {} in {} (started from {}): {} succeeded ({:.1}%), gate {:.0}%: {}",
        r.demos,
        r.dataset,
        r.task,
        match r.start {
            ReplayStart::Seed => "their seeds",
            ReplayStart::State => "their first simulator states",
        },
        r.succeeded,
        100.0 * r.success_rate,
        100.0 * r.min_success,
        if r.passed { "passed" } else { "FAILED" }
    );
    println!(
        "largest start-observation difference: {:.3e}; {:.1} s",
        r.max_start_obs_diff, r.wall_s
    );
    for f in &r.failures {
        println!(
            "  failed: {}{} after {} steps",
            f.demo,
            f.seed.map(|s| format!(" (seed {s})")).unwrap_or_default(),
            f.steps
        );
    }
    if let Some(p) = out {
        crate::results::write_result(p, &r)?;
        println!("wrote {}", p.display());
    }
    r.check()
}
