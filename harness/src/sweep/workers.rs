//! Worker processes for `segbench sweep --jobs N` and `segbench regress --jobs N`: the
//! training jobs (each with every evaluation of its model) are split over N single-threaded
//! child processes, longest first to the least-loaded worker, so the split is deterministic
//! and every worker computes the same one from the same graph. Datasets are shared inputs:
//! a worker collects what its trainings need (published by an atomic rename, so two workers
//! making the same dataset is harmless). Every job's output depends only on its key, so
//! results are byte-identical whatever N is (tested). The children's output is forwarded
//! line by line with a `[worker i]` prefix.

use std::collections::HashSet;
use std::io::{BufRead, BufReader, Read};
use std::path::Path;
use std::process::{Command, Stdio};

use super::graph::JobGraph;
use crate::error::{io_err, HarnessError};

/// Cost weight of one evaluation episode relative to one training step, for balancing
/// workers (measured: 0.04-0.7 s per episode against ~0.06 s per step).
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

/// Splits the training jobs `train_keys` of `graph` (with their evaluations) over `n`
/// workers: longest first, each to the least-loaded worker (ties to the lowest index).
/// Within a worker, keys keep the order of `train_keys`.
pub fn partition(graph: &JobGraph, train_keys: &[&str], n: usize) -> Vec<Vec<String>> {
    let n = n.max(1);
    let mut order: Vec<(f64, usize)> = train_keys
        .iter()
        .enumerate()
        .map(|(i, k)| (train_cost(graph, k), i))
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
            p.into_iter().map(|i| train_keys[i].to_string()).collect()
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

/// Parses a `--worker i/n` value; `command` names who sets it in the message.
pub fn parse_worker(s: &str, command: &str) -> Result<(usize, usize), HarnessError> {
    let bad = || HarnessError::Invalid {
        what: "--worker".into(),
        value: s.to_string(),
        accepted: format!("i/n with 0 <= i < n (set by `segbench {command} --jobs n`)"),
    };
    let (i, n) = s.split_once('/').ok_or_else(bad)?;
    let i: usize = i.trim().parse().map_err(|_| bad())?;
    let n: usize = n.trim().parse().map_err(|_| bad())?;
    if n == 0 || i >= n {
        return Err(bad());
    }
    Ok((i, n))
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

/// Starts one child per non-empty part (`command(i)` builds worker i's command line),
/// forwards their output, waits for all of them, and returns the workers that failed (as
/// `worker i (exit status)`). `exe` names the program in I/O errors.
pub fn run_children(
    exe: &Path,
    parts: &[Vec<String>],
    command: impl Fn(usize) -> Command,
) -> Result<Vec<String>, HarnessError> {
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
        let mut child = command(i)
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
    Ok(failed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worker_specs() {
        assert_eq!(parse_worker("1/2", "sweep").unwrap(), (1, 2));
        for bad in ["2/2", "0/0", "x", "1"] {
            let e = parse_worker(bad, "sweep").unwrap_err().to_string();
            assert!(e.contains("--worker") && e.contains("sweep --jobs"), "{e}");
        }
    }
}
