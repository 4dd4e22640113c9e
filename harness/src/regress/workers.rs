//! `--jobs N`: a regression sweep run as N single-threaded worker processes on disjoint
//! training jobs (the split and the child handling are `sweep::workers`', shared with
//! `segbench sweep --jobs`), each a `segbench regress --worker i/n` child.

use std::path::Path;
use std::process::Command;

use super::inject::{load_sweep_injected, Injection};
use super::RegressOptions;
use crate::error::{io_err, HarnessError};
use crate::results::write_plan;
use crate::sweep::graph::JobGraph;
use crate::sweep::run::{run_sweep, RunOptions};
use crate::sweep::workers::{parse_worker, partition, run_children, sub_graph};

/// Every training job of `graph` split over `n` workers.
fn all_parts(graph: &JobGraph, n: usize) -> Vec<Vec<String>> {
    let keys: Vec<&str> = graph.trains.iter().map(|t| t.key.as_str()).collect();
    partition(graph, &keys, n)
}

/// Runs `graph` into `out` in this process; a failed job fails the regression run.
pub fn run_graph(
    graph: &JobGraph,
    text: &str,
    out: &Path,
    progress: bool,
) -> Result<(), HarnessError> {
    let opts = RunOptions {
        progress,
        ..RunOptions::new(out)
    };
    let summary = run_sweep(graph, text, &opts)?;
    if summary.failed.is_empty() {
        return Ok(());
    }
    let list: Vec<String> = summary
        .failed
        .iter()
        .map(|f| format!("{} {}: {}", f.kind, f.job, f.error))
        .collect();
    Err(HarnessError::Invalid {
        what: format!("sweep `{}` in `{}`", graph.name, out.display()),
        value: format!("{} failed job(s): {}", list.len(), list.join("; ")),
        accepted: "every job succeeding (a regression check needs every cell)".into(),
    })
}

/// Runs worker `worker` (`i/n`) of a `--jobs n` regression run: its part of the sweep, with
/// the parent's injections.
pub fn run_worker(
    sweep: &Path,
    out: &Path,
    worker: &str,
    inject: &[Injection],
) -> Result<(), HarnessError> {
    let (i, n) = parse_worker(worker, "regress")?;
    let (graph, text) = load_sweep_injected(sweep, inject)?;
    let parts = all_parts(&graph, n);
    run_graph(&sub_graph(&graph, &parts[i]), &text, out, false)
}

/// Runs `graph` into `out` as `opts.jobs` worker processes of `opts.exe`, then writes the
/// whole graph's plan (each worker wrote its own part's).
pub fn run_parallel(
    graph: &JobGraph,
    opts: &RegressOptions,
    out: &Path,
) -> Result<(), HarnessError> {
    let exe = opts.exe.as_ref().ok_or_else(|| HarnessError::Invalid {
        what: "--jobs".into(),
        value: opts.jobs.to_string(),
        accepted: "1, unless the segbench executable is known (the CLI passes itself)".into(),
    })?;
    std::fs::create_dir_all(out).map_err(io_err(out))?;
    let parts = all_parts(graph, opts.jobs);
    let n = parts.len();
    let failed = run_children(exe, &parts, |i| {
        let mut cmd = Command::new(exe);
        cmd.arg("--threads")
            .arg(opts.threads.max(1).to_string())
            .arg("regress")
            .arg("--sweep")
            .arg(&opts.sweep)
            .arg("--reference")
            .arg(&opts.reference)
            .arg("--out")
            .arg(out)
            .arg("--worker")
            .arg(format!("{i}/{n}"));
        for inj in &opts.inject {
            cmd.arg("--inject").arg(inj.to_string());
        }
        cmd
    })?;
    // Each worker wrote its own part as plan.json; the table wants the whole sweep's.
    write_plan(out, graph)?;
    if failed.is_empty() {
        Ok(())
    } else {
        Err(HarnessError::Invalid {
            what: format!("sweep `{}` in `{}`", graph.name, out.display()),
            value: format!("{} failed (their output is above)", failed.join(", ")),
            accepted: "every worker succeeding".into(),
        })
    }
}
