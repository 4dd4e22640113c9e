//! Where each shard of a sweep stands, from the result store alone: `segbench sweep --status
//! DIR` works whether or not the machines (or the Slurm cluster) that ran the shards are
//! still up.
//!
//! A shard's runner writes `shards/<i>-of-<n>.json` when it starts (phase `running`, with
//! host, pid and the Slurm job id when inside one) and again when it ends (`done` or
//! `failed`, with the failed jobs' count). The job markers of [`super::status`] are the truth
//! about what finished; the state file only says what happened to the process. A shard whose
//! record says `running` but whose process is gone (same host, pid dead; or a Slurm job that
//! `squeue` no longer lists) was killed; without a record and with jobs left it is
//! `missing` (never started, or started by an older segbench).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::graph::JobGraph;
use super::shard::Shard;
use super::status::{eval_status, train_status, Status};
use crate::atomic::write_json_atomic;
use crate::error::{io_err, HarnessError};
use crate::results::{read_plan, read_result};

/// Directory of the state files, under a sweep's output directory.
pub const SHARDS_DIR: &str = "shards";

/// What a shard's process last said.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Started, not yet ended.
    Running,
    /// Ended with every job of the shard succeeding.
    Done,
    /// Ended with failed jobs.
    Failed,
}

/// `shards/<i>-of-<n>.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardRecord {
    /// `i/n`.
    pub shard: String,
    /// What the process last said.
    pub phase: Phase,
    /// Host it ran on.
    pub host: String,
    /// Its process id.
    pub pid: u32,
    /// `SLURM_JOB_ID` (with `_<task>` for an array task) when run by Slurm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slurm_job: Option<String>,
    /// UTC start.
    pub started: String,
    /// UTC end.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ended: Option<String>,
    /// Failed jobs (phase `failed`).
    #[serde(default)]
    pub failed_jobs: usize,
}

/// Path of shard `s`'s record under `out`.
pub fn record_path(out: &Path, s: Shard) -> PathBuf {
    out.join(SHARDS_DIR)
        .join(format!("{}-of-{}.json", s.index, s.count))
}

/// This machine's host name.
pub fn hostname() -> String {
    crate::machine::hostname().unwrap_or_else(|| "unknown-host".into())
}

/// The Slurm job this process runs in, if any (`<array job>_<task>` for array tasks).
pub fn slurm_job_here() -> Option<String> {
    let array = std::env::var("SLURM_ARRAY_JOB_ID").ok();
    let task = std::env::var("SLURM_ARRAY_TASK_ID").ok();
    match (array, task) {
        (Some(a), Some(t)) => Some(format!("{a}_{t}")),
        _ => std::env::var("SLURM_JOB_ID").ok(),
    }
}

/// Writes the record of a shard that is starting.
pub fn write_started(out: &Path, s: Shard) -> Result<ShardRecord, HarnessError> {
    let rec = ShardRecord {
        shard: s.to_string(),
        phase: Phase::Running,
        host: hostname(),
        pid: std::process::id(),
        slurm_job: slurm_job_here(),
        started: crate::regress::reference::utc_now(),
        ended: None,
        failed_jobs: 0,
    };
    let dir = out.join(SHARDS_DIR);
    std::fs::create_dir_all(&dir).map_err(io_err(&dir))?;
    write_json_atomic(&record_path(out, s), &rec)?;
    Ok(rec)
}

/// Rewrites a started record as ended.
pub fn write_ended(
    out: &Path,
    s: Shard,
    mut rec: ShardRecord,
    failed_jobs: usize,
) -> Result<(), HarnessError> {
    rec.phase = if failed_jobs == 0 {
        Phase::Done
    } else {
        Phase::Failed
    };
    rec.failed_jobs = failed_jobs;
    rec.ended = Some(crate::regress::reference::utc_now());
    write_json_atomic(&record_path(out, s), &rec)
}

/// A shard's state as `--status` prints it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ShardState {
    /// Every job finished.
    Done,
    /// Its process runs (or may run, on a host this one cannot check).
    Running,
    /// Its process ended with failed jobs.
    Failed,
    /// Its record says running but its process is gone.
    Killed,
    /// No record and jobs left.
    Missing,
}

impl ShardState {
    /// As printed.
    pub fn label(&self) -> &'static str {
        match self {
            ShardState::Done => "done",
            ShardState::Running => "running",
            ShardState::Failed => "failed",
            ShardState::Killed => "killed",
            ShardState::Missing => "missing",
        }
    }

    /// Whether a resubmission should run this shard again.
    pub fn needs_rerun(&self) -> bool {
        !matches!(self, ShardState::Done | ShardState::Running)
    }
}

/// One shard's row of `--status`.
#[derive(Debug, Clone)]
pub struct ShardRow {
    /// Which shard.
    pub shard: Shard,
    /// Its state.
    pub state: ShardState,
    /// Finished training and evaluation jobs of the shard.
    pub jobs_done: usize,
    /// All training and evaluation jobs of the shard.
    pub jobs: usize,
    /// Its last record, if any.
    pub record: Option<ShardRecord>,
}

fn pid_alive(pid: u32) -> bool {
    Path::new(&format!("/proc/{pid}")).exists()
}

/// Whether Slurm still lists `job` (None when `squeue` cannot be asked).
fn slurm_lists(job: &str) -> Option<bool> {
    let out = std::process::Command::new("squeue")
        .args(["-h", "-o", "%i", "-j", job])
        .stderr(std::process::Stdio::null())
        .output()
        .ok()?;
    if !out.status.success() {
        // squeue fails for a job id it has forgotten; a controller it cannot reach also
        // fails, so only a clean empty answer counts as "gone".
        return None;
    }
    Some(!String::from_utf8_lossy(&out.stdout).trim().is_empty())
}

/// Counts a shard's finished jobs (trainings and evaluations).
fn progress(graph: &JobGraph, out: &Path, s: Shard) -> Result<(usize, usize), HarnessError> {
    let jobs = s.select(graph);
    let mut done = 0;
    for t in &jobs.trains {
        done += usize::from(train_status(out, t)? == Status::Done);
    }
    for e in &jobs.evals {
        done += usize::from(eval_status(out, e)? == Status::Done);
    }
    Ok((done, jobs.trains.len() + jobs.evals.len()))
}

/// The state of shard `s` of `graph` in `out`.
pub fn shard_row(graph: &JobGraph, out: &Path, s: Shard) -> Result<ShardRow, HarnessError> {
    let (jobs_done, jobs) = progress(graph, out, s)?;
    let path = record_path(out, s);
    let record: Option<ShardRecord> = path.is_file().then(|| read_result(&path)).transpose()?;
    let state = match &record {
        Some(r) if r.phase == Phase::Running => {
            let gone = if r.host == hostname() {
                !pid_alive(r.pid)
            } else {
                r.slurm_job
                    .as_deref()
                    .and_then(slurm_lists)
                    .map(|listed| !listed)
                    .unwrap_or(false)
            };
            if gone {
                ShardState::Killed
            } else {
                ShardState::Running
            }
        }
        _ if jobs_done == jobs => ShardState::Done,
        Some(r) if r.phase == Phase::Failed => ShardState::Failed,
        // Ended "done" but jobs are missing now (deleted since, or the sweep grew).
        Some(_) => ShardState::Missing,
        None => ShardState::Missing,
    };
    Ok(ShardRow {
        shard: s,
        state,
        jobs_done,
        jobs,
        record,
    })
}

/// Every shard's state for a sweep split `count` ways; reads the plan from `out`.
pub fn shard_rows(out: &Path, count: u64) -> Result<(JobGraph, Vec<ShardRow>), HarnessError> {
    let graph = read_plan(out)?.ok_or_else(|| HarnessError::Invalid {
        what: "sweep results directory".into(),
        value: out.display().to_string(),
        accepted: "a directory written by `segbench sweep` (with plan.json)".into(),
    })?;
    let rows = (0..count)
        .map(|index| shard_row(&graph, out, Shard { index, count }))
        .collect::<Result<Vec<_>, _>>()?;
    Ok((graph, rows))
}

/// The shard counts that records under `out` were written for (largest first).
pub fn recorded_counts(out: &Path) -> Vec<u64> {
    let mut counts: Vec<u64> = std::fs::read_dir(out.join(SHARDS_DIR))
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().to_string();
            let stem = name.strip_suffix(".json")?;
            stem.split_once("-of-")?.1.parse().ok()
        })
        .collect();
    counts.sort_unstable_by(|a, b| b.cmp(a));
    counts.dedup();
    counts
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_round_trip_and_paths() {
        let dir = tempfile::tempdir().unwrap();
        let s = Shard { index: 1, count: 3 };
        let rec = write_started(dir.path(), s).unwrap();
        assert_eq!(rec.phase, Phase::Running);
        assert_eq!(rec.pid, std::process::id());
        write_ended(dir.path(), s, rec, 2).unwrap();
        let back: ShardRecord = read_result(&record_path(dir.path(), s)).unwrap();
        assert_eq!((back.phase, back.failed_jobs), (Phase::Failed, 2));
        assert!(record_path(dir.path(), s).ends_with("shards/1-of-3.json"));
        assert_eq!(recorded_counts(dir.path()), [3]);
        assert!(!pid_alive(u32::MAX));
        assert!(pid_alive(std::process::id()));
    }
}
