//! `segbench regress`: the arguments and the printed comparison around
//! [`crate::regress::regress`]; fails on a DROP or MISSING cell, prints the gate's rule and
//! power with `--explain` (no compute), and runs one worker of a `--jobs n` run when called
//! with the hidden `--worker i/n`.

use std::path::PathBuf;

use crate::error::HarnessError;
use crate::regress::compare::{check_confidence, count_cell};
use crate::regress::power::explain_lines;
use crate::regress::workers::run_worker;
use crate::regress::{
    command_line, parse_injection, read_reference, regress, Existing, Injection, RegressOptions,
    Status, DEFAULT_CONFIDENCE,
};

/// `segbench regress` arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct RegressArgs {
    /// Sweep file to run (configs/sweeps/*.toml).
    #[arg(long)]
    pub sweep: PathBuf,
    /// Reference CSV (results/reference/SWEEP.csv).
    #[arg(long)]
    pub reference: PathBuf,
    /// Rewrite the reference from this run instead of checking against it.
    #[arg(long)]
    pub update: bool,
    /// Output directory of the sweep (default results/regress/SWEEP_NAME, started afresh
    /// on every run; a directory given here that already holds results needs --fresh or
    /// --reuse).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// When the output directory already holds results: keep its finished jobs and run only
    /// the missing ones (finished jobs are not re-run, even if the code changed since).
    #[arg(long, conflicts_with = "fresh")]
    pub reuse: bool,
    /// When the output directory already holds a sweep's results: delete them first.
    #[arg(long)]
    pub fresh: bool,
    /// Family-wise confidence of the drop test over all cells (Holm), in (0.5, 1): the
    /// chance that an unchanged policy fails the gate is at most 1 - confidence.
    #[arg(long, default_value_t = DEFAULT_CONFIDENCE)]
    pub confidence: f64,
    /// Print the gate's rule and each reference cell's exact power to catch a 15-point
    /// drop, then stop (runs nothing).
    #[arg(long, conflicts_with_all = ["update", "worker"])]
    pub explain: bool,
    /// Deliberate regression for testing the gate: an inference override VARIANT:KEY=VALUE
    /// applied to one variant before the run (repeatable), e.g. `SegDiff:mode=rand`.
    #[arg(long, value_name = "VARIANT:KEY=VALUE")]
    pub inject: Vec<String>,
    /// Reuse the datasets and trained models of an earlier run of this sweep (its output
    /// directory), so only the evaluations run.
    #[arg(long, value_name = "DIR")]
    pub models_from: Option<PathBuf>,
    /// Worker processes running the sweep side by side (each single-threaded). The results
    /// do not depend on it.
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Internal: run worker i of n of a `--jobs n` run.
    #[arg(long, hide = true)]
    pub worker: Option<String>,
}

/// `segbench regress ...`: prints the comparison; fails on a DROP or MISSING cell.
pub fn run(args: &RegressArgs, threads: usize) -> Result<(), HarnessError> {
    let inject: Vec<Injection> = args
        .inject
        .iter()
        .map(|s| parse_injection(s))
        .collect::<Result<_, _>>()?;
    if let Some(w) = &args.worker {
        let out = args.out.clone().ok_or_else(|| HarnessError::Invalid {
            what: "--worker".into(),
            value: w.clone(),
            accepted: "only with --out (set by `segbench regress --jobs n`)".into(),
        })?;
        return run_worker(&args.sweep, &out, w, &inject);
    }
    if args.explain {
        return explain(args);
    }
    if args.jobs == 0 {
        return Err(HarnessError::Invalid {
            what: "--jobs".into(),
            value: "0".into(),
            accepted: "1 or more worker processes".into(),
        });
    }
    let opts = RegressOptions {
        sweep: args.sweep.clone(),
        reference: args.reference.clone(),
        update: args.update,
        out: args.out.clone(),
        // The default directory is regress's own scratch space: a rerun starts it afresh.
        // A directory named with --out may hold anything, so it is only replaced on request.
        existing: if args.reuse {
            Existing::Reuse
        } else if args.fresh || args.out.is_none() {
            Existing::Fresh
        } else {
            Existing::Refuse
        },
        confidence: args.confidence,
        jobs: args.jobs,
        threads,
        exe: std::env::current_exe().ok(),
        progress: true,
        inject,
        models_from: args.models_from.clone(),
    };
    let o = regress(&opts)?;
    println!();
    print!("{}", o.report.markdown());
    for n in &o.notes {
        println!("note: {n}");
    }
    let reference = args.reference.display();
    println!(
        "regress {} vs {reference}: {} (sweep {:.0}s, results in {})",
        args.sweep.display(),
        o.report.summary(),
        o.sweep_s,
        o.out.display()
    );
    if o.updated {
        println!(
            "wrote {reference} ({} cells); commit it with the change that moved the numbers",
            o.current.len()
        );
        return Ok(());
    }
    if o.report.count(Status::New) > 0 {
        println!(
            "warning: {} cell(s) are not in the reference and were not checked; add them with \
             `{}`",
            o.report.count(Status::New),
            command_line(
                &args.sweep.display().to_string(),
                &reference.to_string(),
                true
            )
        );
    }
    if !o.report.failed() {
        return Ok(());
    }
    println!("\nFailing cells:\n{}", o.report.failures_markdown());
    let list: Vec<String> = o
        .report
        .rows
        .iter()
        .filter(|r| r.status.fails())
        .map(|r| {
            format!(
                "{} {}: {} -> {}",
                r.status.label(),
                r.id,
                count_cell(r.reference.as_ref()),
                count_cell(r.current.as_ref())
            )
        })
        .collect();
    Err(HarnessError::Invalid {
        what: format!("success rates of `{}`", args.sweep.display()),
        value: list.join("; "),
        accepted: format!(
            "every reference cell present and none significantly below its reference rate \
             (Holm's rule at family-wise {:.0}% confidence); if the change is intended, regenerate the reference \
             with `{}` and commit it",
            100.0 * o.report.confidence,
            command_line(
                &args.sweep.display().to_string(),
                &reference.to_string(),
                true
            )
        ),
    })
}

/// `segbench regress --explain`: the rule and the power of the reference's cells.
fn explain(args: &RegressArgs) -> Result<(), HarnessError> {
    let alpha = 1.0 - check_confidence(args.confidence)?;
    let r = read_reference(&args.reference)?;
    println!(
        "gate {} ({} cells, reference {}, made {} on {})",
        args.sweep.display(),
        r.cells.len(),
        args.reference.display(),
        r.meta.get("date").map(String::as_str).unwrap_or("?"),
        r.meta
            .get("cpu")
            .or_else(|| r.meta.get("machine"))
            .map(String::as_str)
            .unwrap_or("an unrecorded machine")
    );
    for l in explain_lines(&r.cells, alpha) {
        println!("{l}");
    }
    let paired = r.cells.iter().filter(|c| c.outcomes.is_some()).count();
    if paired < r.cells.len() {
        println!(
            "- {} of {} reference cells have no per-episode outcomes (older layout): they are \
             checked with the unpaired test, whose power is lower than shown; regenerate with \
             `{}`",
            r.cells.len() - paired,
            r.cells.len(),
            command_line(
                &args.sweep.display().to_string(),
                &args.reference.display().to_string(),
                true
            )
        );
    }
    Ok(())
}
