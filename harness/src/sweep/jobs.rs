//! The three kinds of sweep job, each publishing its outputs atomically and its marker last:
//! a collection (dataset, then `data/<key>.json`), a training (`segbench train`'s outputs,
//! then `job.json`) and an evaluation (`resolved_config.json`, then `eval_info.json` with
//! its `sweep_job` block). An evaluation identical to a finished one (same key under
//! another variant label) copies its episodes instead of rolling out again.

use std::path::Path;
use std::time::Instant;

use indicatif::ProgressBar;

use super::graph::{CollectNode, EvalNode, JobGraph, TrainNode};
use super::keys::{canonical_json, DEMO_SEED_SCHEME};
use super::status::{describe_eval, describe_train};
use crate::atomic::write_atomic;
use crate::checkpoint::TrainDemos;
use crate::cmd::collect::collect;
use crate::cmd::eval::{eval_traced, EvalJob};
use crate::cmd::replay::{replay, ReplayJob, ReplayReport};
use crate::cmd::train::{train, TrainJob};
use crate::error::{io_err, HarnessError};
use crate::results::{
    collect_marker_path, read_result, replay_report_path, weights_path, write_result,
    CollectMarker, EvalInfo, ResolvedConfig, SweepJob, TrainMarker, EVAL_INFO, RECON_CSV,
    RESOLVED_CONFIG, TRAIN_MARKER,
};
use crate::trace::TRACE_DIR;

/// Collects a dataset under a name private to this process, passes it through the replay
/// gate (unless `min_success` is 0), then publishes it by rename.
pub fn run_collect(out: &Path, c: &CollectNode, min_success: f64) -> Result<(), HarnessError> {
    if let Some(src) = &c.source {
        // Only reached when the file went missing after the sweep was expanded.
        return Err(HarnessError::Io {
            path: src.display().to_string(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "dataset file is gone"),
        });
    }
    let final_path = out.join(c.rel_path());
    let dir = final_path.parent().unwrap_or(out).to_path_buf();
    std::fs::create_dir_all(&dir).map_err(io_err(&dir))?;
    // Private to this process and host (shards on several nodes may collect the same
    // dataset at once); what killed collectors of this path left is removed first.
    segbench_core::temp_names::remove_dead_temps(&final_path, "part");
    let tmp = segbench_core::temp_names::private_temp(&final_path, "part");
    let collected = collect(&c.task, c.n_demos, &tmp, false).and_then(|r| {
        if min_success > 0.0 {
            gate(&tmp, &final_path, None, min_success)?;
        }
        Ok(r)
    });
    let report = match collected {
        Ok(r) => r,
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            return Err(e);
        }
    };
    // The marker goes first: the dataset's existence is what marks the collection done
    // (`status::collect_status`), so a process killed between the two writes must leave a
    // marker without a dataset (collected again on resume, the marker rewritten) and never
    // a dataset without its marker (and the marker's temporary file) for good.
    let marker = write_result(
        &collect_marker_path(&final_path),
        &CollectMarker {
            key: c.key.clone(),
            task: report.task,
            n_demos: report.kept,
            attempts: report.attempts,
            demo_seeds: report.seeds,
            seed_scheme: DEMO_SEED_SCHEME.to_string(),
        },
    );
    if let Err(e) = marker {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    std::fs::rename(&tmp, &final_path).map_err(io_err(&final_path))
}

/// Replays `file` (named `published` in the report) and writes the report beside the sweep's
/// dataset path, passed or not; errors when the gate fails.
fn gate(
    file: &Path,
    published: &Path,
    max_demos: Option<usize>,
    min_success: f64,
) -> Result<ReplayReport, HarnessError> {
    let mut report = replay(&ReplayJob {
        dataset: file.to_path_buf(),
        task: None,
        max_demos,
        min_success,
    })?;
    report.dataset = published.display().to_string();
    write_result(&replay_report_path(published), &report)?;
    report.check()?;
    Ok(report)
}

/// The replay gate of an existing dataset (`[datasets]`) over the demos a training takes
/// from it, once per sweep directory: a passed report for the same demo count and gate is
/// reused. Returns whether the file was replayed now.
pub fn gate_source(out: &Path, c: &CollectNode, min_success: f64) -> Result<bool, HarnessError> {
    let Some(src) = &c.source else {
        return Ok(false);
    };
    let at = out.join(c.rel_path());
    if let Ok(r) = read_result::<ReplayReport>(&replay_report_path(&at)) {
        if r.passed && r.demos == c.n_demos && r.min_success == min_success {
            return Ok(false);
        }
    }
    if let Some(dir) = at.parent() {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    }
    let mut report = replay(&ReplayJob {
        dataset: src.clone(),
        task: Some(c.task.clone()),
        max_demos: Some(c.n_demos),
        min_success,
    })?;
    report.dataset = src.display().to_string();
    write_result(&replay_report_path(&at), &report)?;
    report.check()?;
    Ok(true)
}

/// Trains one model; returns a warning when the trainer resolved a different config than
/// the one the key hashes (a policy whose `resolve` and `train` disagree).
pub fn run_train(
    out: &Path,
    t: &TrainNode,
    dataset: &CollectNode,
    bar: &ProgressBar,
    on_steps: &mut dyn FnMut(u64),
) -> Result<Option<String>, HarnessError> {
    let dir = out.join(t.rel_dir());
    let job = TrainJob {
        policy: t.policy.clone(),
        task: Some(t.task.clone()),
        demos: dataset.dataset_path(out),
        max_demos: dataset.max_demos(),
        profile: t.profile.clone(),
        config: None,
        sets: t.sets.clone(),
        seed: t.seed,
        out: dir.clone(),
        dump_recon: Some(dir.join(RECON_CSV)),
    };
    let desc = describe_train(t);
    let t0 = Instant::now();
    let info = train(&job, &mut |p| {
        bar.set_length(p.total);
        bar.set_position(p.step);
        on_steps(p.step);
        bar.set_message(format!("{desc} loss {:.4}", p.mean_loss));
    })?;
    let mismatch = canonical_json(&info.config) != canonical_json(&t.config);
    write_result(
        &dir.join(TRAIN_MARKER),
        &TrainMarker {
            key: t.key.clone(),
            collect_key: t.collect_key.clone(),
            task: t.task.clone(),
            n_demos: t.n_demos,
            policy: t.policy.clone(),
            profile: t.profile.clone(),
            sets: t.sets.iter().cloned().collect(),
            seed: t.seed,
            variants: t.variants.clone(),
            config: t.config.clone(),
            config_mismatch: mismatch,
            summary: info.summary,
            train_s: t0.elapsed().as_secs_f64(),
        },
    )?;
    Ok(mismatch.then(|| {
        format!(
            "{desc}: the trainer resolved a config different from the hashed one (see {}/{TRAIN_MARKER})",
            t.rel_dir().display()
        )
    }))
}

/// The `sweep_job` block of an evaluation of `graph`'s model `t`.
fn sweep_job(graph: &JobGraph, t: &TrainNode, e: &EvalNode) -> SweepJob {
    SweepJob {
        sweep: graph.name.clone(),
        variant: e.variant.clone(),
        variant_index: e.variant_index,
        task: e.task.clone(),
        n_demos: e.n_demos,
        seed: e.seed,
        policy: e.policy.clone(),
        profile: e.profile.clone(),
        train_sets: e.train_sets.iter().cloned().collect(),
        eval_sets: e.overrides.iter().cloned().collect(),
        eval_key: e.key.clone(),
        train_key: e.train_key.clone(),
        collect_key: e.collect_key.clone(),
        job_dir: e.rel_dir().display().to_string(),
        train_dir: t.rel_dir().display().to_string(),
    }
}

/// Evaluates one job, writing resolved_config.json then eval_info.json; returns the
/// success rate. With `reuse`, the episodes are copied from the finished job directory of
/// an identical job (another variant label with the same key).
pub fn run_eval(
    out: &Path,
    graph: &JobGraph,
    t: &TrainNode,
    e: &EvalNode,
    bar: &ProgressBar,
    reuse: Option<&Path>,
    on_episodes: &mut dyn FnMut(usize),
) -> Result<f64, HarnessError> {
    let dir = out.join(e.rel_dir());
    let job = sweep_job(graph, t, e);
    write_result(
        &dir.join(RESOLVED_CONFIG),
        &ResolvedConfig {
            sweep_job: job.clone(),
            train_config: t.config.clone(),
            overrides: e.overrides.iter().cloned().collect(),
            rollout: e.rollout.clone(),
        },
    )?;
    let mut info: EvalInfo = match reuse {
        // Same key: same model, task, overrides and rollout, so the same (deterministic)
        // episodes; copy them instead of rolling out again.
        Some(src) => {
            copy_traces(src, &dir)?;
            read_result(&src.join(EVAL_INFO))?
        }
        None => {
            let job = EvalJob {
                checkpoint: weights_path(&out.join(t.rel_dir())),
                task: Some(e.task.clone()),
                overrides: e.overrides.clone(),
                rollout: e.rollout.clone(),
                out: None,
                // The dataset this model trained on, for SegDiff's delta at another IS / SS.
                demos: graph.collect(&t.collect_key).map(|c| TrainDemos {
                    path: c.dataset_path(out),
                    max_demos: c.max_demos(),
                }),
            };
            let desc = describe_eval(e);
            let (mut ok, mut n) = (0usize, 0usize);
            eval_traced(&job, Some(&dir), &mut |r| {
                n += 1;
                ok += usize::from(r.success);
                bar.set_message(format!("{desc} {ok}/{n}"));
                bar.inc(1);
                on_episodes(n);
            })?
        }
    };
    info.sweep_job = Some(job);
    write_result(&dir.join(EVAL_INFO), &info)?;
    Ok(info.aggregated.success_rate)
}

/// Copies a reused evaluation's traces (if it has any) into `dir/traces`, each file
/// atomically, so a reused cell has the same traces as the cell it copies.
fn copy_traces(src: &Path, dir: &Path) -> Result<(), HarnessError> {
    let from = src.join(TRACE_DIR);
    let Ok(entries) = std::fs::read_dir(&from) else {
        return Ok(());
    };
    let io = |path: &Path, source| HarnessError::Io {
        path: path.display().to_string(),
        source,
    };
    for entry in entries {
        let entry = entry.map_err(|e| io(&from, e))?;
        let name = entry.file_name();
        if !name.to_string_lossy().ends_with(".json.gz") {
            continue;
        }
        let bytes = std::fs::read(entry.path()).map_err(|e| io(&entry.path(), e))?;
        write_atomic(&dir.join(TRACE_DIR).join(name), &bytes)?;
    }
    Ok(())
}
