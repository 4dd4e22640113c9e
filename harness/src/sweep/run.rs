//! Running one shard of a sweep: resumable, atomic, with progress bars and a time-left
//! estimate. The output directory's layout is [`crate::results`]'s; every file is
//! published by an atomic rename and each job's marker ([`super::status`]) is written after
//! all its other outputs ([`super::jobs`]), so a process killed at any moment leaves
//! finished jobs intact and in-flight jobs unfinished, and a rerun skips what is finished
//! and redoes only the rest. Jobs run one at a time (compute is single-threaded); machines
//! or array tasks split a sweep with `--shard`. A failing job is reported and its
//! dependents skipped, the rest of the shard still runs.

use std::collections::{HashMap, HashSet};
use std::path::PathBuf;
use std::time::Instant;

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde::Serialize;

use super::graph::{EvalNode, JobGraph};
use super::jobs::{gate_source, run_collect, run_eval, run_train};
use super::requirements;
use super::shard::Shard;
use super::shard_state;
use super::status::{
    collect_status, describe_collect, describe_eval, describe_train, eval_status, train_status,
    Status,
};
use super::time_left::{fmt_secs, train_units, TimeLeft, COLLECT, EVAL, TRAIN};
use super::workers::partition;
use crate::atomic::write_atomic;
use crate::error::{io_err, HarnessError};
use crate::progress;
use crate::results::{write_plan, SWEEP_COPY};

/// How to run a sweep.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Output directory (`results/<sweep>`).
    pub out: PathBuf,
    /// Which shard to run (default `0/1`: everything).
    pub shard: Shard,
    /// Only report what would run.
    pub dry_run: bool,
    /// Draw progress bars (they are also hidden when stderr is not a terminal).
    pub progress: bool,
    /// Re-run evaluations whose directory holds results of another configuration
    /// (default: refuse, naming them).
    pub replace_stale: bool,
    /// `(i, n)`: run only worker i's part of the shard's trainings (a `sweep --jobs n`
    /// child, [`super::workers::partition`]); the parent records the shard's state, so a
    /// worker writes no shard record.
    pub worker: Option<(usize, usize)>,
    /// The training keys of `worker`, as the parent split them (only unfinished trainings);
    /// `None`: the worker computes the split of all the shard's trainings itself.
    pub worker_keys: Option<Vec<String>>,
}

impl RunOptions {
    /// Options for running everything into `out` with progress bars.
    pub fn new(out: impl Into<PathBuf>) -> Self {
        RunOptions {
            out: out.into(),
            shard: Shard::default(),
            dry_run: false,
            progress: true,
            replace_stale: false,
            worker: None,
            worker_keys: None,
        }
    }
}

/// A job that failed, with its error.
#[derive(Debug, Clone, Serialize)]
pub struct JobFailure {
    /// `collect`, `train` or `eval`.
    pub kind: String,
    /// Job description.
    pub job: String,
    /// The error message.
    pub error: String,
}

/// Jobs run and skipped by kind.
#[derive(Debug, Clone, Default, Serialize)]
pub struct KindCount {
    /// Jobs executed to completion.
    pub ran: usize,
    /// Jobs skipped because their output existed.
    pub skipped: usize,
}

/// What a run did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RunSummary {
    /// Shard that ran.
    pub shard: String,
    /// Collections.
    pub collect: KindCount,
    /// Trainings.
    pub train: KindCount,
    /// Evaluations.
    pub eval: KindCount,
    /// Failed jobs (dependents of a failed job are listed too).
    pub failed: Vec<JobFailure>,
    /// Wall time in seconds.
    pub wall_s: f64,
    /// Keys of the shard's trainings that are unfinished (the model or one of its
    /// evaluations missing), in graph order, as read at the start: what `--jobs` splits.
    pub unfinished_trains: Vec<String>,
}

impl RunSummary {
    /// Records a failed job.
    fn fail(&mut self, kind: &str, job: String, error: String) {
        self.failed.push(JobFailure {
            kind: kind.into(),
            job,
            error,
        });
    }

    /// Records the pending ones of `evals` (indices into `pending`) as failed for `reason`.
    fn fail_evals(&mut self, evals: &[(usize, &EvalNode)], pending: &[bool], reason: &str) {
        for (i, e) in evals {
            if pending[*i] {
                self.fail("eval", describe_eval(e), reason.to_string());
            }
        }
    }
}

/// Runs (or, with `dry_run`, only inspects) one shard of a sweep. `sweep_text` is copied
/// to `sweep.toml` for provenance.
pub fn run_sweep(
    graph: &JobGraph,
    sweep_text: &str,
    opts: &RunOptions,
) -> Result<RunSummary, HarnessError> {
    let t_start = Instant::now();
    let out = &opts.out;
    let mut jobs = opts.shard.select(graph);
    if let Some((i, n)) = opts.worker {
        let keys: Vec<&str> = jobs.trains.iter().map(|t| t.key.as_str()).collect();
        let mine: HashSet<String> = match &opts.worker_keys {
            Some(given) => {
                let known: HashSet<&str> = keys.iter().copied().collect();
                if let Some(bad) = given.iter().find(|k| !known.contains(k.as_str())) {
                    return Err(HarnessError::Invalid {
                        what: "--worker-keys".into(),
                        value: bad.clone(),
                        accepted: format!(
                            "training keys of shard {} of this sweep (set by `sweep --jobs`)",
                            opts.shard
                        ),
                    });
                }
                given.iter().cloned().collect()
            }
            None => partition(graph, &keys, n)
                .into_iter()
                .nth(i)
                .unwrap_or_default()
                .into_iter()
                .collect(),
        };
        jobs.trains.retain(|t| mine.contains(&t.key));
        jobs.evals.retain(|e| mine.contains(&e.train_key));
        let needed: HashSet<&str> = jobs.trains.iter().map(|t| t.collect_key.as_str()).collect();
        jobs.collects.retain(|c| needed.contains(c.key.as_str()));
    }
    let mut summary = RunSummary {
        shard: opts.shard.to_string(),
        ..Default::default()
    };

    let train_st = jobs
        .trains
        .iter()
        .map(|t| train_status(out, t))
        .collect::<Result<Vec<_>, _>>()?;
    let eval_st = jobs
        .evals
        .iter()
        .map(|e| eval_status(out, e))
        .collect::<Result<Vec<_>, _>>()?;
    // Refuse to mix configurations in one results directory before spending any compute.
    let is_stale = |s: &Status| matches!(s, Status::Stale(_));
    let stale: Vec<String> = jobs
        .evals
        .iter()
        .zip(&eval_st)
        .filter(|(_, s)| is_stale(s))
        .map(|(e, _)| e.rel_dir().display().to_string())
        .chain(
            jobs.trains
                .iter()
                .zip(&train_st)
                .filter(|(_, s)| is_stale(s))
                .map(|(t, _)| t.rel_dir().display().to_string()),
        )
        .collect();
    if !stale.is_empty() && !opts.replace_stale {
        return Err(HarnessError::Invalid {
            what: format!("results directory `{}`", out.display()),
            value: format!(
                "{} job director{} holding results of another configuration, e.g. {}",
                stale.len(),
                if stale.len() == 1 { "y" } else { "ies" },
                stale[0]
            ),
            accepted: "a directory of this sweep's results: use another --out, delete those \
                       directories, or pass --replace-stale to re-run them"
                .into(),
        });
    }
    // Each pending training's policy against its task's observation fields, before any
    // compute (and in a dry run).
    let collected: HashSet<&str> = jobs
        .collects
        .iter()
        .filter(|c| c.source.is_none())
        .map(|c| c.key.as_str())
        .collect();
    requirements::check_trainings(
        jobs.trains
            .iter()
            .zip(&train_st)
            .filter(|(_, s)| **s != Status::Done)
            .map(|(t, _)| *t),
        |t| collected.contains(t.collect_key.as_str()),
    )?;
    let eval_missing: HashSet<&str> = jobs
        .evals
        .iter()
        .zip(&eval_st)
        .filter(|(_, s)| **s != Status::Done)
        .map(|(e, _)| e.train_key.as_str())
        .collect();
    summary.unfinished_trains = jobs
        .trains
        .iter()
        .zip(&train_st)
        .filter(|(t, s)| **s != Status::Done || eval_missing.contains(t.key.as_str()))
        .map(|(t, _)| t.key.clone())
        .collect();
    if opts.dry_run {
        return Ok(summary);
    }

    std::fs::create_dir_all(out).map_err(io_err(out))?;
    write_plan(out, graph)?;
    write_atomic(&out.join(SWEEP_COPY), sweep_text.as_bytes())?;
    // What happened to this shard's process, for `segbench sweep --status`.
    let record = if opts.worker.is_none() {
        Some(shard_state::write_started(out, opts.shard)?)
    } else {
        None
    };

    // What is left to do. A collection runs only when a pending training needs it.
    let train_pending: Vec<bool> = train_st.iter().map(|s| *s != Status::Done).collect();
    let needed_collects: HashSet<&str> = jobs
        .trains
        .iter()
        .zip(&train_pending)
        .filter(|(_, p)| **p)
        .map(|(t, _)| t.collect_key.as_str())
        .collect();
    let collect_pending: HashMap<&str, bool> = jobs
        .collects
        .iter()
        .map(|c| {
            let p =
                needed_collects.contains(c.key.as_str()) && collect_status(out, c) != Status::Done;
            (c.key.as_str(), p)
        })
        .collect();
    let eval_pending: Vec<bool> = eval_st.iter().map(|s| *s != Status::Done).collect();
    summary.collect.skipped = collect_pending.values().filter(|p| !**p).count();
    summary.train.skipped = train_pending.iter().filter(|p| !**p).count();
    summary.eval.skipped = eval_pending.iter().filter(|p| !**p).count();
    let mut pending_units = [0.0f64; 3];
    for c in &jobs.collects {
        if collect_pending
            .get(c.key.as_str())
            .copied()
            .unwrap_or(false)
        {
            pending_units[COLLECT] += c.n_demos as f64;
        }
    }
    for (t, p) in jobs.trains.iter().zip(&train_pending) {
        if *p {
            pending_units[TRAIN] += train_units(t);
        }
    }
    for (e, p) in jobs.evals.iter().zip(&eval_pending) {
        if *p {
            pending_units[EVAL] += e.rollout.episodes as f64;
        }
    }
    let n_pending = collect_pending.values().filter(|p| **p).count()
        + train_pending.iter().filter(|p| **p).count()
        + eval_pending.iter().filter(|p| **p).count();
    let n_skipped = summary.collect.skipped + summary.train.skipped + summary.eval.skipped;

    let multi = MultiProgress::new();
    if !opts.progress {
        multi.set_draw_target(ProgressDrawTarget::hidden());
    }
    let say = |line: String| multi.suspend(|| println!("{line}"));
    say(format!(
        "sweep {} shard {}: {} jobs to run, {} already finished (out: {})",
        graph.name,
        opts.shard,
        n_pending,
        n_skipped,
        out.display()
    ));
    let overall = multi.add(ProgressBar::new(n_pending as u64));
    overall.set_style(
        ProgressStyle::with_template("{msg:40} [{bar:30}] {pos}/{len} jobs {elapsed_precise}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let mut time_left = TimeLeft::default();
    let label = format!("sweep {}", graph.name);
    let show_left = |rest: Option<f64>| {
        let rest = rest.map(fmt_secs).unwrap_or_else(|| "?".into());
        overall.set_message(format!("{label} eta {rest}"));
    };
    let update_overall = |tl: &TimeLeft, pending: [f64; 3]| show_left(tl.remaining(pending));
    update_overall(&time_left, pending_units);

    let mut evals_of: HashMap<&str, Vec<(usize, &EvalNode)>> = HashMap::new();
    for (i, e) in jobs.evals.iter().enumerate() {
        evals_of
            .entry(e.train_key.as_str())
            .or_default()
            .push((i, e));
    }
    // Finished evaluations by key, so a second variant with an identical job copies it.
    let mut done_evals: HashMap<&str, PathBuf> = jobs
        .evals
        .iter()
        .zip(&eval_pending)
        .filter(|(_, p)| !**p)
        .map(|(e, _)| (e.key.as_str(), e.rel_dir()))
        .collect();
    let mut failed_collects: HashMap<String, String> = HashMap::new();
    let mut done_collects: HashSet<String> = HashSet::new();
    let mut finished = 0usize;

    for (ti, t) in jobs.trains.iter().enumerate() {
        let my_evals = evals_of.get(t.key.as_str()).cloned().unwrap_or_default();
        if train_pending[ti] {
            // 1. The dataset.
            let c = graph
                .collect(&t.collect_key)
                .ok_or_else(|| HarnessError::Invalid {
                    what: "job graph".into(),
                    value: format!("training {} without collection {}", t.key, t.collect_key),
                    accepted: "a graph from sweep::expand".into(),
                })?;
            let pending = collect_pending
                .get(c.key.as_str())
                .copied()
                .unwrap_or(false);
            let to_collect =
                pending && !done_collects.contains(&c.key) && !failed_collects.contains_key(&c.key);
            // Another worker process (or shard) may have published the dataset since this
            // one planned: `sweep --jobs 2` collected Lift's 100 demos twice (session 20)
            // when the second worker's training reached it. Look again before collecting.
            if to_collect && collect_status(out, c) == Status::Done {
                pending_units[COLLECT] -= c.n_demos as f64;
                summary.collect.skipped += 1;
                done_collects.insert(c.key.clone());
                finished += 1;
                say(format!(
                    "[{finished}/{n_pending}] {} (published meanwhile by another process)",
                    describe_collect(c)
                ));
                overall.inc(1);
            } else if to_collect {
                let t0 = Instant::now();
                let desc = describe_collect(c);
                overall.set_message(format!("{label}: {desc}"));
                match run_collect(out, c, graph.replay_min_success) {
                    Ok(()) => {
                        let secs = t0.elapsed().as_secs_f64();
                        time_left.record(COLLECT, secs, c.n_demos as f64);
                        pending_units[COLLECT] -= c.n_demos as f64;
                        summary.collect.ran += 1;
                        done_collects.insert(c.key.clone());
                        finished += 1;
                        say(format!("[{finished}/{n_pending}] {desc} ({secs:.1}s)"));
                    }
                    Err(e) => {
                        let msg = e.to_string();
                        say(format!("FAILED {desc}: {msg}"));
                        summary.fail("collect", desc, msg.clone());
                        failed_collects.insert(c.key.clone(), msg);
                    }
                }
                overall.inc(1);
                update_overall(&time_left, pending_units);
            }
            // An existing dataset's replay gate, once, before its first training.
            if c.source.is_some()
                && graph.replay_min_success > 0.0
                && !done_collects.contains(&c.key)
                && !failed_collects.contains_key(&c.key)
            {
                let desc = format!("replay gate {}", describe_collect(c));
                let t0 = Instant::now();
                match gate_source(out, c, graph.replay_min_success) {
                    Ok(ran) => {
                        done_collects.insert(c.key.clone());
                        if ran {
                            say(format!(
                                "{desc} passed ({:.1}s)",
                                t0.elapsed().as_secs_f64()
                            ));
                        }
                    }
                    Err(e) => {
                        let msg = e.to_string();
                        say(format!("FAILED {desc}: {msg}"));
                        summary.fail("collect", desc, msg.clone());
                        failed_collects.insert(c.key.clone(), msg);
                    }
                }
            }
            if let Some(msg) = failed_collects.get(&t.collect_key) {
                let reason = format!("its dataset failed: {msg}");
                summary.fail("train", describe_train(t), reason.clone());
                summary.fail_evals(&my_evals, &eval_pending, &reason);
                continue;
            }
            // 2. The model.
            let desc = describe_train(t);
            let t0 = Instant::now();
            let bar = multi.add(progress::bar(train_units(t) as u64, &desc));
            let res = run_train(out, t, c, &bar, &mut |steps| {
                show_left(time_left.remaining_live(
                    pending_units,
                    TRAIN,
                    steps as f64,
                    t0.elapsed().as_secs_f64(),
                ))
            });
            bar.finish_and_clear();
            multi.remove(&bar);
            overall.inc(1);
            let train_failed = res.is_err();
            match res {
                Ok(warning) => {
                    let secs = t0.elapsed().as_secs_f64();
                    time_left.record(TRAIN, secs, train_units(t));
                    summary.train.ran += 1;
                    finished += 1;
                    say(format!("[{finished}/{n_pending}] {desc} ({secs:.1}s)"));
                    if let Some(w) = warning {
                        say(format!("warning: {w}"));
                    }
                }
                Err(e) => {
                    let msg = e.to_string();
                    say(format!("FAILED {desc}: {msg}"));
                    summary.fail("train", desc, msg.clone());
                    let reason = format!("its model failed to train: {msg}");
                    summary.fail_evals(&my_evals, &eval_pending, &reason);
                }
            }
            pending_units[TRAIN] -= train_units(t);
            update_overall(&time_left, pending_units);
            if train_failed {
                continue;
            }
        }
        // 3. Its evaluations.
        for (i, e) in &my_evals {
            if !eval_pending[*i] {
                continue;
            }
            let desc = describe_eval(e);
            let t0 = Instant::now();
            let bar = multi.add(progress::bar(e.rollout.episodes as u64, &desc));
            let reuse = done_evals.get(e.key.as_str()).map(|d| out.join(d));
            let res = run_eval(out, graph, t, e, &bar, reuse.as_deref(), &mut |episodes| {
                show_left(time_left.remaining_live(
                    pending_units,
                    EVAL,
                    episodes as f64,
                    t0.elapsed().as_secs_f64(),
                ))
            });
            bar.finish_and_clear();
            multi.remove(&bar);
            overall.inc(1);
            let episodes = e.rollout.episodes as f64;
            pending_units[EVAL] -= episodes;
            match res {
                Ok(rate) => {
                    let secs = t0.elapsed().as_secs_f64();
                    summary.eval.ran += 1;
                    finished += 1;
                    let how = match &reuse {
                        Some(d) => format!("copied from the identical job {}", d.display()),
                        None => {
                            time_left.record(EVAL, secs, episodes);
                            format!("{secs:.1}s")
                        }
                    };
                    say(format!(
                        "[{finished}/{n_pending}] {desc}: success {:.1}% ({how})",
                        100.0 * rate
                    ));
                    done_evals
                        .entry(e.key.as_str())
                        .or_insert_with(|| e.rel_dir());
                }
                Err(err) => {
                    let msg = err.to_string();
                    say(format!("FAILED {desc}: {msg}"));
                    summary.fail("eval", desc, msg);
                }
            }
            update_overall(&time_left, pending_units);
        }
    }
    overall.finish_and_clear();
    summary.wall_s = t_start.elapsed().as_secs_f64();
    say(format!(
        "sweep {} shard {}: ran {} collect, {} train, {} eval; skipped {} finished; {} failed; {:.1}s",
        graph.name,
        opts.shard,
        summary.collect.ran,
        summary.train.ran,
        summary.eval.ran,
        n_skipped,
        summary.failed.len(),
        summary.wall_s
    ));
    if let Some(record) = record {
        shard_state::write_ended(out, opts.shard, record, summary.failed.len())?;
    }
    Ok(summary)
}
