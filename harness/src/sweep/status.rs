//! Whether each job of a sweep is finished, pending or holds another configuration's
//! results, read from the job's marker in the output directory (see [`crate::results`]).
//!
//! A collection is done while its dataset file exists; a training when its `job.json`
//! names its key and the weights exist; an evaluation when its `eval_info.json` carries its
//! key in `sweep_job`. A marker that cannot be read as its type is an error naming the file
//! and the field, not a job to redo. [`plan_status`] lists a shard's jobs for `--dry-run`.

use std::path::{Path, PathBuf};

use serde::Serialize;

use super::graph::{CollectNode, EvalNode, JobGraph, TrainNode};
use super::shard::Shard;
use crate::error::HarnessError;
use crate::results::{read_result, weights_path, EvalInfo, TrainMarker, EVAL_INFO, TRAIN_MARKER};

/// Whether a job's output exists.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub enum Status {
    /// Finished (its marker names this job's key).
    Done,
    /// Not started or interrupted.
    Pending,
    /// Its place holds the output of a different configuration.
    Stale(String),
}

/// One line of a dry run.
#[derive(Debug, Clone, Serialize)]
pub struct PlannedJob {
    /// `collect`, `train` or `eval`.
    pub kind: &'static str,
    /// Description.
    pub job: String,
    /// Path relative to the output directory.
    pub path: PathBuf,
    /// Whether it would run.
    pub status: Status,
}

/// Whether a collection's dataset exists (an existing dataset is never collected: it is done
/// while its file is there).
pub fn collect_status(out: &Path, c: &CollectNode) -> Status {
    if c.dataset_path(out).is_file() {
        Status::Done
    } else {
        Status::Pending
    }
}

/// Whether a training job finished (its marker names its key and the weights exist).
pub fn train_status(out: &Path, t: &TrainNode) -> Result<Status, HarnessError> {
    let dir = out.join(t.rel_dir());
    let path = dir.join(TRAIN_MARKER);
    if !path.exists() {
        return Ok(Status::Pending);
    }
    let marker: TrainMarker = read_result(&path)?;
    Ok(if marker.key != t.key {
        Status::Stale(marker.key)
    } else if weights_path(&dir).is_file() {
        Status::Done
    } else {
        Status::Pending
    })
}

/// Whether an evaluation finished (its eval_info.json carries this job's key).
pub fn eval_status(out: &Path, e: &EvalNode) -> Result<Status, HarnessError> {
    let path = out.join(e.rel_dir()).join(EVAL_INFO);
    if !path.exists() {
        return Ok(Status::Pending);
    }
    let info: EvalInfo = read_result(&path)?;
    Ok(match info.sweep_job {
        Some(job) if job.eval_key == e.key => Status::Done,
        Some(job) => Status::Stale(job.eval_key),
        None => Status::Stale("<no sweep_job.eval_key>".into()),
    })
}

/// A collection as printed.
pub fn describe_collect(c: &CollectNode) -> String {
    match &c.source {
        Some(p) => format!(
            "dataset {} ({}, first {} demos)",
            c.task,
            p.display(),
            c.n_demos
        ),
        None => format!("collect {} x{} demos", c.task, c.n_demos),
    }
}

/// A training as printed.
pub fn describe_train(t: &TrainNode) -> String {
    format!(
        "train {} {} demos{} seed{} [{}]",
        t.policy,
        t.task,
        t.n_demos,
        t.seed,
        &t.key[..8.min(t.key.len())]
    )
}

/// An evaluation as printed.
pub fn describe_eval(e: &EvalNode) -> String {
    format!("eval {}", e.rel_dir().display())
}

/// The status of every job of `shard`, in execution order (for `--dry-run`).
pub fn plan_status(
    graph: &JobGraph,
    shard: Shard,
    out: &Path,
) -> Result<Vec<PlannedJob>, HarnessError> {
    let jobs = shard.select(graph);
    let collects = jobs.collects.iter().map(|c| {
        let status = Ok(collect_status(out, c));
        ("collect", describe_collect(c), c.rel_path(), status)
    });
    let trains = jobs.trains.iter().map(|t| {
        let status = train_status(out, t);
        ("train", describe_train(t), t.rel_dir(), status)
    });
    let evals = jobs.evals.iter().map(|e| {
        let status = eval_status(out, e);
        ("eval", describe_eval(e), e.rel_dir(), status)
    });
    collects
        .chain(trains)
        .chain(evals)
        .map(|(kind, job, path, status)| {
            Ok(PlannedJob {
                kind,
                job,
                path,
                status: status?,
            })
        })
        .collect()
}
