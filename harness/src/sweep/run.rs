//! Running one shard of a sweep: resumable, atomic, with progress bars and an ETA.
//!
//! Layout under the output directory:
//!
//! ```text
//! plan.json, sweep.toml                 the expanded graph and the sweep file, for the table
//! data/<collect-key>.hdf5 (+ .json)     demo datasets
//! train/<train-key>/                    model.safetensors, model.json, train_info.json,
//!                                       recon.csv (per-sample DDIM reconstruction RMSE),
//!                                       job.json (written last: the "finished" marker)
//! <task>/<variant>/demos<N>/seed<k>/    resolved_config.json, eval_info.json (written last,
//!                                       carries its keys in `sweep_job`)
//! ```
//!
//! Every file is published by an atomic rename and each job's marker is written after all
//! its other outputs, so a process killed at any moment leaves finished jobs intact and
//! in-flight jobs unfinished; a rerun skips what is finished and redoes only the rest.
//! Jobs run one at a time (compute is single-threaded); machines or array tasks split a
//! sweep with `--shard`. A failing job is reported and its dependents skipped, the rest of
//! the shard still runs.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::time::Instant;

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde::Serialize;

use super::graph::{canonical_json, short, CollectNode, EvalNode, JobGraph, TrainNode};
use super::shard::Shard;
use crate::atomic::{write_atomic, write_json_atomic};
use crate::error::HarnessError;
use crate::eval_cmd::{eval, EvalJob};
use crate::progress;
use crate::train_cmd::{train, weights_path, TrainJob};

/// Name of the marker a finished training job writes last.
pub const TRAIN_MARKER: &str = "job.json";
/// Name of an evaluation's result (its finished marker).
pub const EVAL_INFO: &str = "eval_info.json";
/// Name of an evaluation's resolved configuration.
pub const RESOLVED_CONFIG: &str = "resolved_config.json";
/// Name of the expanded graph at the top of the output directory.
pub const PLAN: &str = "plan.json";
/// Per-sample reconstruction RMSE CSV inside a training directory.
pub const RECON_CSV: &str = "recon.csv";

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
        }
    }
}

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

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> HarnessError + '_ {
    move |source| HarnessError::Io {
        path: path.display().to_string(),
        source,
    }
}

fn read_json(path: &Path) -> Option<serde_json::Value> {
    let text = std::fs::read_to_string(path).ok()?;
    serde_json::from_str(&text).ok()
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
pub fn train_status(out: &Path, t: &TrainNode) -> Status {
    let dir = out.join(t.rel_dir());
    match read_json(&dir.join(TRAIN_MARKER)) {
        None => Status::Pending,
        Some(j) => match j.get("key").and_then(|k| k.as_str()) {
            Some(k) if k == t.key && weights_path(&dir).is_file() => Status::Done,
            Some(k) if k == t.key => Status::Pending,
            other => Status::Stale(other.unwrap_or("<no key>").to_string()),
        },
    }
}

/// Whether an evaluation finished (its eval_info.json carries this job's key).
pub fn eval_status(out: &Path, e: &EvalNode) -> Status {
    let path = out.join(e.rel_dir()).join(EVAL_INFO);
    if !path.exists() {
        return Status::Pending;
    }
    match read_json(&path) {
        None => Status::Stale("<unreadable eval_info.json>".into()),
        Some(j) => match j.pointer("/sweep_job/eval_key").and_then(|k| k.as_str()) {
            Some(k) if k == e.key => Status::Done,
            other => Status::Stale(other.unwrap_or("<no sweep_job.eval_key>").to_string()),
        },
    }
}

fn describe_collect(c: &CollectNode) -> String {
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

fn describe_train(t: &TrainNode) -> String {
    format!(
        "train {} {} demos{} seed{} [{}]",
        t.policy,
        t.task,
        t.n_demos,
        t.seed,
        &t.key[..8.min(t.key.len())]
    )
}

fn describe_eval(e: &EvalNode) -> String {
    format!("eval {}", e.rel_dir().display())
}

/// The status of every job of `opts.shard`, in execution order (for `--dry-run`).
pub fn plan_status(graph: &JobGraph, opts: &RunOptions) -> Vec<PlannedJob> {
    let jobs = opts.shard.select(graph);
    let mut lines = Vec::new();
    for c in &jobs.collects {
        lines.push(PlannedJob {
            kind: "collect",
            job: describe_collect(c),
            path: c.rel_path(),
            status: collect_status(&opts.out, c),
        });
    }
    for t in &jobs.trains {
        lines.push(PlannedJob {
            kind: "train",
            job: describe_train(t),
            path: t.rel_dir(),
            status: train_status(&opts.out, t),
        });
    }
    for e in &jobs.evals {
        lines.push(PlannedJob {
            kind: "eval",
            job: describe_eval(e),
            path: e.rel_dir(),
            status: eval_status(&opts.out, e),
        });
    }
    lines
}

/// Seconds per unit of work (demo, training step, episode), learned as jobs finish, for
/// an ETA that weighs a 3000-step training more than a 10-episode evaluation.
#[derive(Default)]
struct Eta {
    // (seconds, units) done so far per kind: collect, train, eval.
    done: [(f64, f64); 3],
}

impl Eta {
    fn record(&mut self, kind: usize, secs: f64, units: f64) {
        self.done[kind].0 += secs;
        self.done[kind].1 += units;
    }

    /// Remaining seconds for `pending` units per kind; None until every kind with pending
    /// work has been timed once.
    fn remaining(&self, pending: [f64; 3]) -> Option<f64> {
        let mut total = 0.0;
        for (&p, &(s, u)) in pending.iter().zip(&self.done) {
            if p <= 0.0 {
                continue;
            }
            if u <= 0.0 {
                return None;
            }
            total += p * s / u;
        }
        Some(total)
    }

    /// As [`Eta::remaining`] while a job of `kind` is running and has done `units` of its
    /// work in `secs`: that progress counts as done and as a timing sample.
    fn remaining_live(
        &self,
        mut pending: [f64; 3],
        kind: usize,
        units: f64,
        secs: f64,
    ) -> Option<f64> {
        pending[kind] = (pending[kind] - units).max(0.0);
        let mut e = Eta { done: self.done };
        if units > 0.0 {
            e.record(kind, secs, units);
        }
        e.remaining(pending)
    }
}

fn fmt_secs(s: f64) -> String {
    let s = s.max(0.0).round() as u64;
    if s >= 3600 {
        format!("{}h{:02}m", s / 3600, (s % 3600) / 60)
    } else if s >= 60 {
        format!("{}m{:02}s", s / 60, s % 60)
    } else {
        format!("{s}s")
    }
}

fn train_units(t: &TrainNode) -> f64 {
    t.train_steps().unwrap_or(1) as f64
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
    let jobs = opts.shard.select(graph);
    let mut summary = RunSummary {
        shard: opts.shard.to_string(),
        ..Default::default()
    };

    // Refuse to mix configurations in one results directory before spending any compute.
    let stale: Vec<String> = jobs
        .evals
        .iter()
        .filter(|e| matches!(eval_status(out, e), Status::Stale(_)))
        .map(|e| e.rel_dir().display().to_string())
        .chain(
            jobs.trains
                .iter()
                .filter(|t| matches!(train_status(out, t), Status::Stale(_)))
                .map(|t| t.rel_dir().display().to_string()),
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
    if opts.dry_run {
        return Ok(summary);
    }

    std::fs::create_dir_all(out).map_err(io_err(out))?;
    write_json_atomic(&out.join(PLAN), graph)?;
    write_atomic(&out.join("sweep.toml"), sweep_text.as_bytes())?;

    // What is left to do. A collection runs only when a pending training needs it.
    let train_pending: Vec<bool> = jobs
        .trains
        .iter()
        .map(|t| train_status(out, t) != Status::Done)
        .collect();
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
    let eval_pending: Vec<bool> = jobs
        .evals
        .iter()
        .map(|e| eval_status(out, e) != Status::Done)
        .collect();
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
            pending_units[0] += c.n_demos as f64;
        }
    }
    for (t, p) in jobs.trains.iter().zip(&train_pending) {
        if *p {
            pending_units[1] += train_units(t);
        }
    }
    for (e, p) in jobs.evals.iter().zip(&eval_pending) {
        if *p {
            pending_units[2] += e.rollout.episodes as f64;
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
    let mut eta = Eta::default();
    let label = format!("sweep {}", graph.name);
    let show_eta = |rest: Option<f64>| {
        let rest = rest.map(fmt_secs).unwrap_or_else(|| "?".into());
        overall.set_message(format!("{label} eta {rest}"));
    };
    let update_overall = |eta: &Eta, pending: [f64; 3]| show_eta(eta.remaining(pending));
    update_overall(&eta, pending_units);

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
            if pending && !done_collects.contains(&c.key) && !failed_collects.contains_key(&c.key) {
                let t0 = Instant::now();
                let desc = describe_collect(c);
                overall.set_message(format!("{label}: {desc}"));
                match run_collect(out, c, opts.shard) {
                    Ok(()) => {
                        let secs = t0.elapsed().as_secs_f64();
                        eta.record(0, secs, c.n_demos as f64);
                        pending_units[0] -= c.n_demos as f64;
                        summary.collect.ran += 1;
                        done_collects.insert(c.key.clone());
                        finished += 1;
                        say(format!("[{finished}/{n_pending}] {desc} ({secs:.1}s)"));
                    }
                    Err(e) => {
                        let msg = e.to_string();
                        say(format!("FAILED {desc}: {msg}"));
                        summary.failed.push(JobFailure {
                            kind: "collect".into(),
                            job: desc,
                            error: msg.clone(),
                        });
                        failed_collects.insert(c.key.clone(), msg);
                    }
                }
                overall.inc(1);
                update_overall(&eta, pending_units);
            }
            if let Some(msg) = failed_collects.get(&t.collect_key) {
                let reason = format!("its dataset failed: {msg}");
                summary.failed.push(JobFailure {
                    kind: "train".into(),
                    job: describe_train(t),
                    error: reason.clone(),
                });
                for (i, e) in &my_evals {
                    if eval_pending[*i] {
                        summary.failed.push(JobFailure {
                            kind: "eval".into(),
                            job: describe_eval(e),
                            error: reason.clone(),
                        });
                    }
                }
                continue;
            }
            // 2. The model.
            let desc = describe_train(t);
            let t0 = Instant::now();
            let bar = multi.add(progress::bar(train_units(t) as u64, &desc));
            let res = run_train(out, t, c, &bar, &mut |steps| {
                show_eta(eta.remaining_live(
                    pending_units,
                    1,
                    steps as f64,
                    t0.elapsed().as_secs_f64(),
                ))
            });
            bar.finish_and_clear();
            multi.remove(&bar);
            overall.inc(1);
            match res {
                Ok(warning) => {
                    let secs = t0.elapsed().as_secs_f64();
                    eta.record(1, secs, train_units(t));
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
                    summary.failed.push(JobFailure {
                        kind: "train".into(),
                        job: desc,
                        error: msg.clone(),
                    });
                    for (i, ev) in &my_evals {
                        if eval_pending[*i] {
                            summary.failed.push(JobFailure {
                                kind: "eval".into(),
                                job: describe_eval(ev),
                                error: format!("its model failed to train: {msg}"),
                            });
                        }
                    }
                    pending_units[1] -= train_units(t);
                    update_overall(&eta, pending_units);
                    continue;
                }
            }
            pending_units[1] -= train_units(t);
            update_overall(&eta, pending_units);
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
                show_eta(eta.remaining_live(
                    pending_units,
                    2,
                    episodes as f64,
                    t0.elapsed().as_secs_f64(),
                ))
            });
            bar.finish_and_clear();
            multi.remove(&bar);
            overall.inc(1);
            let episodes = e.rollout.episodes as f64;
            pending_units[2] -= episodes;
            match res {
                Ok(rate) => {
                    let secs = t0.elapsed().as_secs_f64();
                    summary.eval.ran += 1;
                    finished += 1;
                    let how = match &reuse {
                        Some(d) => format!("copied from the identical job {}", d.display()),
                        None => {
                            eta.record(2, secs, episodes);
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
                    summary.failed.push(JobFailure {
                        kind: "eval".into(),
                        job: desc,
                        error: msg,
                    });
                }
            }
            update_overall(&eta, pending_units);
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
    Ok(summary)
}

/// Collects a dataset under a name private to this process, then publishes it by rename.
fn run_collect(out: &Path, c: &CollectNode, shard: Shard) -> Result<(), HarnessError> {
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
    let tmp = dir.join(format!(
        "{}.hdf5.part-s{}of{}-{}",
        short(&c.key),
        shard.index,
        shard.count,
        std::process::id()
    ));
    let report = match crate::collect::collect(&c.task, c.n_demos, &tmp, false) {
        Ok(r) => r,
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            return Err(e);
        }
    };
    std::fs::rename(&tmp, &final_path).map_err(io_err(&final_path))?;
    write_json_atomic(
        &final_path.with_extension("json"),
        &serde_json::json!({
            "key": c.key,
            "task": report.task,
            "n_demos": report.kept,
            "attempts": report.attempts,
            "demo_seeds": report.seeds,
            "seed_scheme": super::graph::DEMO_SEED_SCHEME,
        }),
    )
}

/// Trains one model; returns a warning when the trainer resolved a different config than
/// the one the key hashes (a policy whose `resolve` and `train` disagree).
fn run_train(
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
    let trained_config = info.get("config").cloned().unwrap_or_default();
    let mismatch = canonical_json(&trained_config) != canonical_json(&t.config);
    write_json_atomic(
        &dir.join(TRAIN_MARKER),
        &serde_json::json!({
            "key": t.key,
            "collect_key": t.collect_key,
            "task": t.task,
            "n_demos": t.n_demos,
            "policy": t.policy,
            "profile": t.profile,
            "sets": t.sets.iter().cloned().collect::<BTreeMap<_, _>>(),
            "seed": t.seed,
            "variants": t.variants,
            "config": t.config,
            "config_mismatch": mismatch,
            "summary": info.get("summary"),
            "train_s": t0.elapsed().as_secs_f64(),
        }),
    )?;
    Ok(mismatch.then(|| {
        format!(
            "{desc}: the trainer resolved a config different from the hashed one (see {}/{TRAIN_MARKER})",
            t.rel_dir().display()
        )
    }))
}

/// Evaluates one job, writing resolved_config.json then eval_info.json; returns the
/// success rate. With `reuse`, the episodes are copied from the finished job directory of
/// an identical job (another variant label with the same key).
fn run_eval(
    out: &Path,
    graph: &JobGraph,
    t: &TrainNode,
    e: &EvalNode,
    bar: &ProgressBar,
    reuse: Option<&Path>,
    on_episodes: &mut dyn FnMut(usize),
) -> Result<f64, HarnessError> {
    let dir = out.join(e.rel_dir());
    let weights = weights_path(&out.join(t.rel_dir()));
    let sweep_job = serde_json::json!({
        "sweep": graph.name,
        "variant": e.variant,
        "variant_index": e.variant_index,
        "task": e.task,
        "n_demos": e.n_demos,
        "seed": e.seed,
        "policy": e.policy,
        "profile": e.profile,
        "train_sets": e.train_sets.iter().cloned().collect::<BTreeMap<_, _>>(),
        "eval_sets": e.overrides.iter().cloned().collect::<BTreeMap<_, _>>(),
        "eval_key": e.key,
        "train_key": e.train_key,
        "collect_key": e.collect_key,
        "job_dir": e.rel_dir().display().to_string(),
        "train_dir": t.rel_dir().display().to_string(),
    });
    write_json_atomic(
        &dir.join(RESOLVED_CONFIG),
        &serde_json::json!({
            "sweep_job": sweep_job,
            "train_config": t.config,
            "overrides": e.overrides.iter().cloned().collect::<BTreeMap<_, _>>(),
            "rollout": e.rollout,
        }),
    )?;
    let mut info = match reuse {
        // Same key: same model, task, overrides and rollout, so the same (deterministic)
        // episodes; copy them instead of rolling out again.
        Some(src) => read_json(&src.join(EVAL_INFO)).ok_or_else(|| HarnessError::Format {
            path: src.join(EVAL_INFO).display().to_string(),
            message: "unreadable result of an identical job".into(),
        })?,
        None => {
            let job = EvalJob {
                checkpoint: weights,
                task: Some(e.task.clone()),
                overrides: e.overrides.clone(),
                rollout: e.rollout.clone(),
                out: None,
            };
            let desc = describe_eval(e);
            let (mut ok, mut n) = (0usize, 0usize);
            eval(&job, &mut |r| {
                n += 1;
                ok += usize::from(r.success);
                bar.set_message(format!("{desc} {ok}/{n}"));
                bar.inc(1);
                on_episodes(n);
            })?
        }
    };
    let rate = info
        .pointer("/aggregated/success_rate")
        .and_then(|v| v.as_f64())
        .unwrap_or(0.0);
    if let Some(obj) = info.as_object_mut() {
        obj.insert("sweep_job".into(), sweep_job);
    }
    write_json_atomic(&dir.join(EVAL_INFO), &info)?;
    Ok(rate)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eta_needs_every_pending_kind_timed() {
        let mut e = Eta::default();
        assert_eq!(e.remaining([0.0, 0.0, 0.0]), Some(0.0));
        assert_eq!(e.remaining([1.0, 0.0, 0.0]), None);
        e.record(0, 2.0, 4.0);
        assert_eq!(e.remaining([8.0, 0.0, 0.0]), Some(4.0));
        assert_eq!(e.remaining([8.0, 10.0, 0.0]), None);
        e.record(1, 10.0, 100.0);
        assert_eq!(e.remaining([8.0, 10.0, 0.0]), Some(5.0));
        // A first training 10 steps in after 1 s: 90 more steps of it, 100 of another.
        let e = Eta::default();
        assert_eq!(
            e.remaining_live([0.0, 200.0, 0.0], 1, 10.0, 1.0),
            Some(19.0)
        );
        assert_eq!(fmt_secs(3725.0), "1h02m");
        assert_eq!(fmt_secs(75.0), "1m15s");
    }
}
