//! `--jobs N`: a regression sweep run as N single-threaded worker processes on disjoint
//! training jobs (longest first to the least-loaded worker, so the split is deterministic),
//! each a `segbench regress --worker i/n` child whose output is forwarded line by line.

use std::collections::HashSet;
use std::io::{BufRead, BufReader, Read};
use std::path::Path;
use std::process::{Command, Stdio};

use super::inject::{load_sweep_injected, Injection};
use super::RegressOptions;
use crate::error::{io_err, HarnessError};
use crate::results::write_plan;
use crate::sweep::graph::JobGraph;
use crate::sweep::run::{run_sweep, RunOptions};

/// Cost weight of one evaluation episode relative to one training step, for balancing
/// `--jobs` workers (measured: 0.04-0.7 s per episode against ~0.06 s per step).
const EPISODE_COST_STEPS: f64 = 5.0;

/// Estimated cost of a training job and its evaluations, in training steps.
fn train_cost(graph: &JobGraph, train_key: &str) -> f64 {
    let steps = graph
        .train(train_key)
        .and_then(|t| t.train_steps())
        .unwrap_or(1000) as f64;
    let episodes: usize = graph
        .evals
        .iter()
        .filter(|e| e.train_key == train_key)
        .map(|e| e.rollout.episodes)
        .sum();
    steps + EPISODE_COST_STEPS * episodes as f64
}

/// Splits the training jobs (with their evaluations) over `n` workers: longest first, each
/// to the least-loaded worker (ties to the lowest index), so the split is deterministic.
pub fn partition(graph: &JobGraph, n: usize) -> Vec<Vec<String>> {
    let n = n.max(1);
    let mut order: Vec<(f64, usize)> = graph
        .trains
        .iter()
        .enumerate()
        .map(|(i, t)| (train_cost(graph, &t.key), i))
        .collect();
    order.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    let mut load = vec![0.0f64; n];
    let mut parts: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (cost, i) in order {
        let w = (0..n)
            .min_by(|&a, &b| load[a].total_cmp(&load[b]).then(a.cmp(&b)))
            .unwrap_or(0);
        load[w] += cost;
        parts[w].push(i);
    }
    parts
        .into_iter()
        .map(|mut p| {
            p.sort();
            p.into_iter().map(|i| graph.trains[i].key.clone()).collect()
        })
        .collect()
}

/// The part of `graph` made of these training jobs, their evaluations and datasets.
pub fn sub_graph(graph: &JobGraph, train_keys: &[String]) -> JobGraph {
    let keys: HashSet<&str> = train_keys.iter().map(String::as_str).collect();
    let mut g = graph.clone();
    g.trains.retain(|t| keys.contains(t.key.as_str()));
    g.evals.retain(|e| keys.contains(e.train_key.as_str()));
    let collects: HashSet<&str> = g.trains.iter().map(|t| t.collect_key.as_str()).collect();
    g.collects.retain(|c| collects.contains(c.key.as_str()));
    g
}

fn parse_worker(s: &str) -> Result<(usize, usize), HarnessError> {
    let bad = || HarnessError::Invalid {
        what: "--worker".into(),
        value: s.to_string(),
        accepted: "i/n with 0 <= i < n (set by `segbench regress --jobs n`)".into(),
    };
    let (i, n) = s.split_once('/').ok_or_else(bad)?;
    let i: usize = i.trim().parse().map_err(|_| bad())?;
    let n: usize = n.trim().parse().map_err(|_| bad())?;
    if n == 0 || i >= n {
        return Err(bad());
    }
    Ok((i, n))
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
    let (i, n) = parse_worker(worker)?;
    let (graph, text) = load_sweep_injected(sweep, inject)?;
    let parts = partition(&graph, n);
    run_graph(&sub_graph(&graph, &parts[i]), &text, out, false)
}

fn forward_lines(
    stream: impl Read + Send + 'static,
    prefix: String,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        for line in BufReader::new(stream).lines() {
            match line {
                Ok(l) => println!("{prefix}{l}"),
                Err(_) => break,
            }
        }
    })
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
    let parts = partition(graph, opts.jobs);
    let n = parts.len();
    let mut children = Vec::new();
    for (i, part) in parts.iter().enumerate() {
        if part.is_empty() {
            continue;
        }
        println!(
            "worker {i}/{n}: {} training job(s) with their evaluations",
            part.len()
        );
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
        let mut child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(io_err(exe))?;
        let prefix = format!("[worker {i}] ");
        let mut threads = Vec::new();
        if let Some(o) = child.stdout.take() {
            threads.push(forward_lines(o, prefix.clone()));
        }
        if let Some(e) = child.stderr.take() {
            threads.push(forward_lines(e, prefix));
        }
        children.push((i, child, threads));
    }
    let mut failed = Vec::new();
    for (i, mut child, threads) in children {
        let status = child.wait().map_err(io_err(exe))?;
        for t in threads {
            let _ = t.join();
        }
        if !status.success() {
            failed.push(format!("worker {i} ({status})"));
        }
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worker_specs() {
        assert_eq!(parse_worker("1/2").unwrap(), (1, 2));
        for bad in ["2/2", "0/0", "x", "1"] {
            assert!(parse_worker(bad).is_err(), "{bad}");
        }
    }
}
