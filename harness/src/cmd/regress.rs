//! `segbench regress`: the arguments and the printed comparison around
//! [`crate::regress::regress`]; fails on a DROP or MISSING cell, and runs one worker of a
//! `--jobs n` run when called with the hidden `--worker i/n`.

use std::path::PathBuf;

use crate::error::HarnessError;
use crate::regress::compare::count_cell;
use crate::regress::workers::run_worker;
use crate::regress::{command_line, regress, Existing, RegressOptions, Status, DEFAULT_CONFIDENCE};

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
    /// One-sided confidence of the per-cell drop test, in (0.5, 1).
    #[arg(long, default_value_t = DEFAULT_CONFIDENCE)]
    pub confidence: f64,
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
    if let Some(w) = &args.worker {
        let out = args.out.clone().ok_or_else(|| HarnessError::Invalid {
            what: "--worker".into(),
            value: w.clone(),
            accepted: "only with --out (set by `segbench regress --jobs n`)".into(),
        })?;
        return run_worker(&args.sweep, &out, w);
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
             (one-sided {:.0}% per cell); if the change is intended, regenerate the reference \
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
