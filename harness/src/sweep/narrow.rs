//! Narrowing a sweep to some of its cells from the command line (`segbench sweep FILE
//! --seeds 1 --tasks robosuite_lift --demos 30 --variant DP`), so one seed or one task of a
//! committed sweep file runs without a hand-edited copy.
//!
//! A narrowing is a filter, never an extension: every value must be one the sweep file
//! already has (an error names the bad value and the accepted ones), so every kept job has
//! exactly the key, directory and result it has in the full sweep, and a narrowed run into
//! the same `--out` is the full run's subset, resumable and mergeable. Only the job lists
//! shrink; the graph's tasks, variants and `[paper]` numbers stay the file's, so the table
//! keeps the file's order and paper column. The plan records the narrowing
//! ([`super::graph::JobGraph::narrowed`]), and the worker children of `--jobs` and the Slurm
//! tasks get the same flags ([`Narrowing::to_args`]).

use std::collections::HashSet;

use serde::{Deserialize, Serialize};

use super::graph::JobGraph;
use super::variants::resolve_task;
use crate::error::HarnessError;

/// The cells a run keeps: each axis `None` (all of the sweep's) or a non-empty subset.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Narrowing {
    /// Task ids (resolved, as the graph's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tasks: Option<Vec<String>>,
    /// Demo counts.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub demos: Option<Vec<usize>>,
    /// Training seeds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seeds: Option<Vec<u64>>,
    /// Variant labels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub variants: Option<Vec<String>>,
}

fn list<T: std::fmt::Display>(v: &[T]) -> String {
    v.iter()
        .map(|x| x.to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

/// The distinct values of several lists, sorted.
fn sorted_union<'a, T: Ord + Copy + 'a>(lists: impl Iterator<Item = &'a Vec<T>>) -> Vec<T> {
    let mut all: Vec<T> = lists.flatten().copied().collect();
    all.sort_unstable();
    all.dedup();
    all
}

/// Checks every requested value against the sweep's values of that axis.
fn check_subset<T: PartialEq + std::fmt::Display>(
    flag: &str,
    wanted: &[T],
    have: &[T],
) -> Result<(), HarnessError> {
    match wanted.iter().find(|w| !have.contains(w)) {
        Some(bad) => Err(HarnessError::Invalid {
            what: flag.into(),
            value: bad.to_string(),
            accepted: format!(
                "values the sweep file has ({}); a narrowing only selects cells, so add a new \
                 one to the file instead",
                list(have)
            ),
        }),
        None => Ok(()),
    }
}

impl Narrowing {
    /// A narrowing from the command line's lists (empty: that axis is not narrowed). Task
    /// names may be bare or versioned, as in a sweep file.
    pub fn from_flags(
        tasks: &[String],
        demos: &[usize],
        seeds: &[u64],
        variants: &[String],
    ) -> Result<Narrowing, HarnessError> {
        let tasks = tasks
            .iter()
            .map(|t| resolve_task("--tasks", t))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Narrowing {
            demos: (!demos.is_empty()).then(|| demos.to_vec()),
            seeds: (!seeds.is_empty()).then(|| seeds.to_vec()),
            variants: (!variants.is_empty()).then(|| variants.to_vec()),
            tasks: (!tasks.is_empty()).then_some(tasks),
        })
    }

    /// Whether nothing is narrowed.
    pub fn is_empty(&self) -> bool {
        self == &Narrowing::default()
    }

    /// The command-line flags that give this narrowing back (for worker children and Slurm
    /// tasks).
    pub fn to_args(&self) -> Vec<String> {
        let mut args = Vec::new();
        let joined = |v: &[String]| v.join(",");
        if let Some(t) = &self.tasks {
            args.extend(["--tasks".to_string(), joined(t)]);
        }
        if let Some(d) = &self.demos {
            let v: Vec<String> = d.iter().map(|x| x.to_string()).collect();
            args.extend(["--demos".to_string(), joined(&v)]);
        }
        if let Some(s) = &self.seeds {
            let v: Vec<String> = s.iter().map(|x| x.to_string()).collect();
            args.extend(["--seeds".to_string(), joined(&v)]);
        }
        for v in self.variants.iter().flatten() {
            // One flag per label: labels may hold commas.
            args.extend(["--variant".to_string(), v.clone()]);
        }
        args
    }

    /// A one-line description (`seeds 1; tasks robosuite_lift-v0`), for the dry run.
    pub fn describe(&self) -> String {
        let mut parts = Vec::new();
        if let Some(t) = &self.tasks {
            parts.push(format!("tasks {}", list(t)));
        }
        if let Some(d) = &self.demos {
            parts.push(format!("demos {}", list(d)));
        }
        if let Some(s) = &self.seeds {
            parts.push(format!("seeds {}", list(s)));
        }
        if let Some(v) = &self.variants {
            parts.push(format!("variants {}", list(v)));
        }
        parts.join("; ")
    }

    /// The graph with only the narrowed cells' jobs: evaluations of the kept (variant, task,
    /// demo count, seed) cells, the trainings they evaluate and the datasets those train on.
    /// Every value must be the sweep's, and something must be left.
    pub fn apply(&self, graph: &JobGraph) -> Result<JobGraph, HarnessError> {
        if self.is_empty() {
            return Ok(graph.clone());
        }
        let labels: Vec<String> = graph.variants.iter().map(|v| v.label.clone()).collect();
        let demos = sorted_union(graph.variants.iter().map(|v| &v.demos));
        let seeds = sorted_union(graph.variants.iter().map(|v| &v.seeds));
        check_subset(
            "--tasks",
            self.tasks.as_deref().unwrap_or(&[]),
            &graph.tasks,
        )?;
        check_subset("--demos", self.demos.as_deref().unwrap_or(&[]), &demos)?;
        check_subset("--seeds", self.seeds.as_deref().unwrap_or(&[]), &seeds)?;
        check_subset(
            "--variant",
            self.variants.as_deref().unwrap_or(&[]),
            &labels,
        )?;
        let mut out = graph.clone();
        out.evals.retain(|e| {
            self.tasks.as_ref().is_none_or(|v| v.contains(&e.task))
                && self.demos.as_ref().is_none_or(|v| v.contains(&e.n_demos))
                && self.seeds.as_ref().is_none_or(|v| v.contains(&e.seed))
                && self
                    .variants
                    .as_ref()
                    .is_none_or(|v| v.contains(&e.variant))
        });
        if out.evals.is_empty() {
            return Err(HarnessError::Invalid {
                what: "sweep narrowing".into(),
                value: self.describe(),
                accepted: "a selection holding at least one of the sweep's cells (a variant \
                           may cover only some tasks, demo counts or seeds: see --dry-run \
                           without the narrowing)"
                    .into(),
            });
        }
        let trains: HashSet<&str> = out.evals.iter().map(|e| e.train_key.as_str()).collect();
        let kept_labels = |key: &str| -> Vec<String> {
            let mut l: Vec<String> = Vec::new();
            for e in out.evals.iter().filter(|e| e.train_key == key) {
                if !l.contains(&e.variant) {
                    l.push(e.variant.clone());
                }
            }
            l
        };
        let mut kept_trains = Vec::new();
        for t in graph
            .trains
            .iter()
            .filter(|t| trains.contains(t.key.as_str()))
        {
            let mut t = t.clone();
            // Keep the graph's label order.
            let kept = kept_labels(&t.key);
            t.variants.retain(|l| kept.contains(l));
            kept_trains.push(t);
        }
        out.trains = kept_trains;
        let collects: HashSet<&str> = out.trains.iter().map(|t| t.collect_key.as_str()).collect();
        out.collects = graph
            .collects
            .iter()
            .filter(|c| collects.contains(c.key.as_str()))
            .cloned()
            .collect();
        out.narrowed = Some(self.clone());
        Ok(out)
    }
}
