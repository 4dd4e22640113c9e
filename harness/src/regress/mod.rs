//! `segbench regress`: CI's success-rate regression check against a committed reference.
//!
//! [`regress`] runs a sweep (by default into a fresh `results/regress/<sweep>`), reads one
//! (task, variant, demos, seed) cell per evaluation with every episode's outcome, and
//! compares each cell with the reference CSV's (`results/reference/<sweep>.csv`). Both sides
//! roll out the same evaluation seeds, so the test is paired and exact (McNemar on the
//! episodes only one side solved), with Holm's rule making the false-alarm rate family-wise;
//! a reference without per-episode outcomes falls back to Newcombe's unpaired interval. The
//! sweep is deterministic on one machine, so with unchanged code the reference is reproduced
//! episode for episode. `update` rewrites the reference (atomically) from the run, with the
//! gate's exact power per cell in its header. The pieces: [`reference`](mod@reference) (the
//! CSV and its provenance header), [`compare`](mod@compare) (the tests and the report),
//! [`exact`] (binomial tails, McNemar, Holm, power), [`power`] (what the gate can see),
//! [`inject`] (deliberate regressions and model reuse, to test the gate), [`workers`]
//! (`--jobs N` worker processes; results do not depend on N). The subcommand is
//! [`crate::cmd::regress`].

use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::atomic::write_atomic;
use crate::error::{io_err, HarnessError};
use crate::results::{read_result, EvalInfo, EVAL_INFO, PLAN, REGRESS_REPORT};
use crate::sweep::graph::JobGraph;
use crate::sweep::keys::short;
use crate::sweep::status::{eval_status, Status as JobStatus};

pub mod compare;
pub mod exact;
pub mod inject;
pub mod power;
pub mod reference;
pub mod workers;

pub use compare::{
    check_confidence, compare, CellTest, Comparison, Report, Status, DEFAULT_CONFIDENCE,
};
pub use inject::{load_sweep_injected, parse_injection, Injection};
pub use reference::{
    command_line, parse_reference, read_reference, render_reference, CellCount, CellId, Outcomes,
    Provenance, Reference, COLUMNS, LEGACY_COLUMNS,
};

/// This run's cells, written beside the results in the reference format (so a later run
/// can be checked against exactly this one: `--reference OUT/regress_cells.csv`).
pub const RUN_CELLS: &str = "regress_cells.csv";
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
    /// Inference overrides applied to variants before the run (`--inject`).
    pub inject: Vec<Injection>,
    /// Reuse the datasets and trained models of an earlier run's output (`--models-from`).
    pub models_from: Option<PathBuf>,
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
            inject: Vec::new(),
            models_from: None,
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

/// Per-episode outcomes of an evaluation when its seeds run `base, base + 1, ...` in
/// episode order (the only layout the paired test can line up), else `None`.
fn outcomes_of(info: &EvalInfo) -> Option<Outcomes> {
    let base = info.per_episode.first()?.seed;
    let consecutive = info
        .per_episode
        .iter()
        .enumerate()
        .all(|(i, e)| e.seed == base.wrapping_add(i as u64));
    consecutive.then(|| Outcomes {
        seed_base: base,
        success: info.per_episode.iter().map(|e| e.success).collect(),
    })
}

/// This run's cells, one per evaluation of the sweep, in sweep order.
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
        let info: EvalInfo = read_result(&path)?;
        cells.push(CellCount {
            id: CellId {
                task: e.task.clone(),
                variant: e.variant.clone(),
                n_demos: e.n_demos,
                seed: e.seed,
            },
            successes: info.successes(),
            episodes: info.per_episode.len(),
            eval_key: short(&e.key).to_string(),
            outcomes: outcomes_of(&info),
        });
    }
    Ok(cells)
}

/// The CPU model a reference was made on: its `cpu` line, else (older files) the CPU field
/// of its `machine` line.
fn reference_cpu(r: &Reference) -> Option<String> {
    r.meta.get("cpu").cloned().or_else(|| {
        r.meta
            .get("machine")
            .and_then(|m| m.split(", ").nth(2))
            .map(str::to_string)
    })
}

/// The note printed when the reference was made on another CPU model.
pub fn cpu_note(reference_cpu: &str, current_cpu: &str) -> String {
    format!(
        "the reference was made on `{reference_cpu}`, this run is on `{current_cpu}`: matrix \
         kernels round differently across CPU models, so the models here are retrained \
         with other rounding and their episodes are not replays of the reference's. The test \
         is unchanged (episode-level, paired, nothing widened), so a drop can also be \
         training noise between two equally good models; if cells fail without a code \
         change, regenerate the reference on this CPU family (README \"CI regression\")"
    )
}

/// Runs the sweep and compares its cells with the reference, or (`update`) rewrites the
/// reference. Drops do not make this fail (see [`Report::failed`]); a missing or malformed
/// reference, a reference of another sweep, or a failed job do.
pub fn regress(opts: &RegressOptions) -> Result<RegressOutcome, HarnessError> {
    let confidence = check_confidence(opts.confidence)?;
    if opts.update && !opts.inject.is_empty() {
        return Err(HarnessError::Invalid {
            what: "--update with --inject".into(),
            value: opts
                .inject
                .iter()
                .map(Injection::to_string)
                .collect::<Vec<_>>()
                .join(", "),
            accepted: "one of them: a reference is never written from a deliberately broken \
                       run"
            .into(),
        });
    }
    let (graph, text) = load_sweep_injected(&opts.sweep, &opts.inject)?;
    // The reference hashes the file as written, not the text with injections appended.
    let sweep_sha = sha256_hex(&crate::sweep::config::read(&opts.sweep)?.1);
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
        let here = crate::machine::cpu_model().unwrap_or_else(|| "unknown CPU".into());
        match reference_cpu(r) {
            Some(cpu) if cpu != here && !opts.update => notes.push(cpu_note(&cpu, &here)),
            _ => {}
        }
        if let Some(sha) = r.meta.get("sweep_sha256") {
            if sha != &sweep_sha {
                notes.push(format!(
                    "{} changed since the reference was made (cells whose configuration \
                     changed say so in the `config` column)",
                    opts.sweep.display()
                ));
            }
        }
    }
    let out = opts.out.clone().unwrap_or_else(|| default_out(&graph.name));
    if let Some(from) = &opts.models_from {
        if from == &out {
            return Err(HarnessError::Invalid {
                what: "--models-from".into(),
                value: from.display().to_string(),
                accepted: "another directory than the run's --out".into(),
            });
        }
    }
    prepare_out(&out, opts.existing)?;
    if let Some(from) = &opts.models_from {
        let n = inject::link_models(&graph, from, &out)?;
        notes.push(format!(
            "reused {n} of {} trained model(s) from {}",
            graph.trains.len(),
            from.display()
        ));
    }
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
    let prov = |reference_path: &Path| Provenance {
        sweep_name: graph.name.clone(),
        sweep_path: opts.sweep.display().to_string(),
        reference_path: reference_path.display().to_string(),
        sweep_sha256: sweep_sha.clone(),
        commit: git_commit(),
        date: utc_now(),
        machine: machine(opts.threads),
        cpu: crate::machine::cpu_model().unwrap_or_else(|| "unknown CPU".into()),
        gate: power::explain_lines(&current, 1.0 - confidence),
        rollout: format!(
            "{} episodes per cell, env seeds {} + i, {} envs in lockstep",
            graph.rollout.episodes, graph.rollout.seed_base, graph.rollout.n_envs
        ),
    };
    if opts.update {
        write_atomic(
            &opts.reference,
            render_reference(&current, &prov(&opts.reference))?.as_bytes(),
        )?;
    }
    let run_cells = out.join(RUN_CELLS);
    write_atomic(
        &run_cells,
        render_reference(&current, &prov(&run_cells))?.as_bytes(),
    )?;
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
