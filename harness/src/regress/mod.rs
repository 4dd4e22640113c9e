//! `segbench regress`: CI's success-rate regression check against a committed reference.
//!
//! [`regress`] runs a sweep (by default into a fresh `results/regress/<sweep>`), reads one
//! (task, variant, demos, seed) cell per evaluation, and compares each cell's success count
//! with the reference CSV's (`results/reference/<sweep>.csv`). A cell is a DROP when the
//! current rate is significantly below the reference rate: the one-sided upper bound of
//! `current - reference` (Newcombe's hybrid score interval built from the Wilson intervals of
//! both cells, so the episode counts of both sides count) is below zero. With 10 episodes a
//! side that takes a fall of about 40 points, so only real breakage fails CI; the sweep is
//! deterministic on one machine, so with unchanged code the reference is reproduced exactly.
//! `update` rewrites the reference (atomically) from the run. The pieces:
//! [`reference`](mod@reference) (the CSV and its provenance header),
//! [`compare`](mod@compare) (the test and the report), [`workers`] (`--jobs N` worker
//! processes; results do not depend on N). The subcommand is [`crate::cmd::regress`].

use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::atomic::write_atomic;
use crate::error::{io_err, HarnessError};
use crate::results::{parse_record, EVAL_INFO, PLAN, REGRESS_REPORT};
use crate::sweep::graph::{load_sweep, JobGraph};
use crate::sweep::keys::short;
use crate::sweep::status::{eval_status, Status as JobStatus};

pub mod compare;
pub mod reference;
pub mod workers;

pub use compare::{check_confidence, compare, Comparison, Report, Status, DEFAULT_CONFIDENCE};
pub use reference::{
    command_line, parse_reference, read_reference, render_reference, CellCount, CellId, Provenance,
    Reference, COLUMNS,
};
use reference::{git_commit, machine, sha256_hex, utc_now};
use workers::{run_graph, run_parallel};

/// What to do with an output directory that already holds results.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Existing {
    /// Refuse, naming the options (default).
    Refuse,
    /// Keep finished jobs; run the missing ones.
    Reuse,
    /// Delete it first (only if it is a sweep directory: it has plan.json).
    Fresh,
}

/// A regression run.
#[derive(Debug, Clone)]
pub struct RegressOptions {
    /// Sweep file.
    pub sweep: PathBuf,
    /// Reference CSV.
    pub reference: PathBuf,
    /// Rewrite the reference instead of checking.
    pub update: bool,
    /// Sweep output directory (default `results/regress/<sweep name>`).
    pub out: Option<PathBuf>,
    /// Handling of an existing output directory.
    pub existing: Existing,
    /// One-sided confidence of each cell's test.
    pub confidence: f64,
    /// Worker processes (1: run in this process).
    pub jobs: usize,
    /// Compute threads of each worker process.
    pub threads: usize,
    /// The `segbench` executable that runs workers (needed when `jobs > 1`).
    pub exe: Option<PathBuf>,
    /// Draw progress bars (hidden anyway when stderr is not a terminal).
    pub progress: bool,
}

impl RegressOptions {
    /// A check of `sweep` against `reference` with the defaults.
    pub fn new(sweep: impl Into<PathBuf>, reference: impl Into<PathBuf>) -> Self {
        RegressOptions {
            sweep: sweep.into(),
            reference: reference.into(),
            update: false,
            out: None,
            existing: Existing::Refuse,
            confidence: DEFAULT_CONFIDENCE,
            jobs: 1,
            threads: 1,
            exe: None,
            progress: false,
        }
    }
}

/// What a regression run found.
#[derive(Debug, Clone)]
pub struct RegressOutcome {
    /// The comparison (against the old reference with `--update`, all `new` if none).
    pub report: Report,
    /// The sweep's output directory.
    pub out: PathBuf,
    /// This run's cells.
    pub current: Vec<CellCount>,
    /// Whether the reference was (re)written.
    pub updated: bool,
    /// Things worth saying that do not fail the check.
    pub notes: Vec<String>,
    /// Wall time of the sweep in seconds.
    pub sweep_s: f64,
}

/// The default output directory of a sweep's regression run.
pub fn default_out(sweep_name: &str) -> PathBuf {
    Path::new("results").join("regress").join(sweep_name)
}

fn prepare_out(out: &Path, existing: Existing) -> Result<(), HarnessError> {
    if out.exists() && !out.is_dir() {
        return Err(HarnessError::Invalid {
            what: "regress output directory".into(),
            value: out.display().to_string(),
            accepted: "a directory (this is a file)".into(),
        });
    }
    let non_empty = out.is_dir()
        && std::fs::read_dir(out)
            .map_err(io_err(out))?
            .next()
            .is_some();
    if !non_empty {
        return Ok(());
    }
    match existing {
        Existing::Reuse => Ok(()),
        Existing::Fresh if out.join(PLAN).is_file() => {
            std::fs::remove_dir_all(out).map_err(io_err(out))
        }
        Existing::Fresh => Err(HarnessError::Invalid {
            what: "regress output directory for --fresh".into(),
            value: out.display().to_string(),
            accepted: format!(
                "a sweep results directory (with {PLAN}); refusing to delete anything else"
            ),
        }),
        Existing::Refuse => Err(HarnessError::Invalid {
            what: "regress output directory".into(),
            value: format!("{} (already holds results)", out.display()),
            accepted: "a new or empty directory; --fresh to delete it first, --reuse to keep \
                       its finished jobs (they are not re-run, so results of an older build \
                       stay), or another --out"
                .into(),
        }),
    }
}

/// This run's cell counts, one per evaluation of the sweep, in sweep order.
pub fn current_cells(graph: &JobGraph, out: &Path) -> Result<Vec<CellCount>, HarnessError> {
    let mut cells = Vec::new();
    for e in &graph.evals {
        let path = out.join(e.rel_dir()).join(EVAL_INFO);
        if eval_status(out, e)? != JobStatus::Done {
            return Err(HarnessError::Invalid {
                what: "sweep result".into(),
                value: path.display().to_string(),
                accepted: "a finished evaluation of this sweep's configuration".into(),
            });
        }
        let rec = parse_record(out, &path)?.ok_or_else(|| HarnessError::Format {
            path: path.display().to_string(),
            message: "no `sweep_job` block".into(),
        })?;
        cells.push(CellCount {
            id: CellId {
                task: e.task.clone(),
                variant: e.variant.clone(),
                n_demos: e.n_demos,
                seed: e.seed,
            },
            successes: rec.successes,
            episodes: rec.episodes,
            eval_key: short(&e.key).to_string(),
        });
    }
    Ok(cells)
}

/// Runs the sweep and compares its cells with the reference, or (`update`) rewrites the
/// reference. Drops do not make this fail (see [`Report::failed`]); a missing or malformed
/// reference, a reference of another sweep, or a failed job do.
pub fn regress(opts: &RegressOptions) -> Result<RegressOutcome, HarnessError> {
    let confidence = check_confidence(opts.confidence)?;
    let (graph, text) = load_sweep(&opts.sweep)?;
    let mut notes = Vec::new();
    // Read the reference before spending any compute.
    let reference = if opts.update {
        match opts
            .reference
            .is_file()
            .then(|| read_reference(&opts.reference))
        {
            Some(Ok(r)) => Some(r),
            Some(Err(e)) => {
                notes.push(format!(
                    "the old reference is unreadable ({e}); replacing it"
                ));
                None
            }
            None => None,
        }
    } else {
        if !opts.reference.is_file() {
            return Err(HarnessError::Invalid {
                what: "reference".into(),
                value: format!("{} (no such file)", opts.reference.display()),
                accepted: format!(
                    "an existing reference CSV; create one with `{}`",
                    command_line(
                        &opts.sweep.display().to_string(),
                        &opts.reference.display().to_string(),
                        true
                    )
                ),
            });
        }
        Some(read_reference(&opts.reference)?)
    };
    if let Some(r) = &reference {
        let origin = opts.reference.display().to_string();
        match r.meta.get("sweep") {
            Some(name) if name != &graph.name && !opts.update => {
                return Err(HarnessError::Invalid {
                    what: format!("reference `{origin}`"),
                    value: format!("made for sweep `{name}`"),
                    accepted: format!("a reference of sweep `{}`", graph.name),
                });
            }
            _ => {}
        }
        if let Some(sha) = r.meta.get("sweep_sha256") {
            if sha != &sha256_hex(&text) {
                notes.push(format!(
                    "{} changed since the reference was made (cells whose configuration \
                     changed say so in the `config` column)",
                    opts.sweep.display()
                ));
            }
        }
    }
    let out = opts.out.clone().unwrap_or_else(|| default_out(&graph.name));
    prepare_out(&out, opts.existing)?;
    let t0 = Instant::now();
    if opts.jobs <= 1 {
        run_graph(&graph, &text, &out, opts.progress)?;
    } else {
        run_parallel(&graph, opts, &out)?;
    }
    let sweep_s = t0.elapsed().as_secs_f64();
    let current = current_cells(&graph, &out)?;
    let old: &[CellCount] = reference
        .as_ref()
        .map(|r| r.cells.as_slice())
        .unwrap_or(&[]);
    let report = compare(old, &current, confidence)?;
    if opts.update {
        let prov = Provenance {
            sweep_name: graph.name.clone(),
            sweep_path: opts.sweep.display().to_string(),
            reference_path: opts.reference.display().to_string(),
            sweep_sha256: sha256_hex(&text),
            commit: git_commit(),
            date: utc_now(),
            machine: machine(opts.threads),
            rollout: format!(
                "{} episodes per cell, env seeds {} + i, {} envs in lockstep",
                graph.rollout.episodes, graph.rollout.seed_base, graph.rollout.n_envs
            ),
        };
        write_atomic(
            &opts.reference,
            render_reference(&current, &prov)?.as_bytes(),
        )?;
    }
    write_atomic(&out.join(REGRESS_REPORT), report.markdown().as_bytes())?;
    Ok(RegressOutcome {
        report,
        out,
        current,
        updated: opts.update,
        notes,
        sweep_s,
    })
}
