//! Expansion of a sweep into its content-addressed job graph: collect -> train -> eval.
//!
//! Every job is keyed by the hash of everything that determines its output ([`super::keys`]),
//! so variants ([`super::variants`]) that differ only at inference time resolve to the same
//! training key and share one trained model, and any change to a training field gives a new
//! key and a new model. The graph is written to the results directory as the plan
//! ([`crate::results::write_plan`]) and read back by the table.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use segbench_policies::api::PolicyEntry;
use segbench_policies::registry as policies;

use super::config::{self, field_err, SweepConfig};
use super::keys::{collect_key, dataset_key, eval_key, short, train_key};
use super::variants::{expand_variants, resolve_task, Variant};
use crate::error::HarnessError;
use crate::results::{dataset_rel, eval_rel, train_rel, PaperCell};
use crate::rollout::RolloutConfig;

/// A demo collection job, or (with `source`) an existing dataset the sweep reads instead.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CollectNode {
    /// Content key (hex SHA-256).
    pub key: String,
    /// Resolved task id.
    pub task: String,
    /// Demos to collect (or to take from the start of `source`).
    pub n_demos: usize,
    /// An existing dataset file (sweep field `datasets`): nothing is collected.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub source: Option<PathBuf>,
}

/// A training job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainNode {
    /// Content key (hex SHA-256).
    pub key: String,
    /// Key of the dataset it trains on.
    pub collect_key: String,
    /// Resolved task id.
    pub task: String,
    /// Demo count of the dataset.
    pub n_demos: usize,
    /// Policy registry name.
    pub policy: String,
    /// Hyperparameter profile.
    pub profile: String,
    /// Training-time overrides as passed to the trainer.
    pub sets: Vec<(String, String)>,
    /// Training seed.
    pub seed: u64,
    /// The fully resolved training config (what the key hashes).
    pub config: serde_json::Value,
    /// Labels of the variants evaluating this model.
    pub variants: Vec<String>,
}

/// An evaluation job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalNode {
    /// Content key (hex SHA-256).
    pub key: String,
    /// Key of the model it evaluates.
    pub train_key: String,
    /// Key of that model's dataset.
    pub collect_key: String,
    /// Resolved task id.
    pub task: String,
    /// Variant label.
    pub variant: String,
    /// Variant slug (directory component).
    pub variant_slug: String,
    /// Variant position in the sweep.
    pub variant_index: usize,
    /// Policy registry name.
    pub policy: String,
    /// Hyperparameter profile.
    pub profile: String,
    /// Demo count.
    pub n_demos: usize,
    /// Training seed.
    pub seed: u64,
    /// Training-time overrides of the model.
    pub train_sets: Vec<(String, String)>,
    /// Inference-time overrides, sorted by key.
    pub overrides: Vec<(String, String)>,
    /// Rollout settings.
    #[serde(deserialize_with = "crate::results::all_fields")]
    pub rollout: RolloutConfig,
}

/// The expanded sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobGraph {
    /// Sweep name.
    pub name: String,
    /// Sweep description.
    pub description: String,
    /// Resolved task ids, in table column order.
    pub tasks: Vec<String>,
    /// Rollout settings of every evaluation.
    #[serde(deserialize_with = "crate::results::all_fields")]
    pub rollout: RolloutConfig,
    /// Variants, in table row order.
    pub variants: Vec<Variant>,
    /// Collections, deduplicated by key.
    pub collects: Vec<CollectNode>,
    /// Trainings, deduplicated by key, in first-use order.
    pub trains: Vec<TrainNode>,
    /// Evaluations, ordered by variant, task, demo count, seed.
    pub evals: Vec<EvalNode>,
    /// The replay gate every dataset passes before training (`SweepConfig::replay_min_success`).
    #[serde(default = "default_gate")]
    pub replay_min_success: f64,
    /// The paper's numbers for some cells (`SweepConfig::paper`), for the table.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub paper: Vec<PaperCell>,
    /// The command line's narrowing (`--seeds` ...), when the job lists hold only some of
    /// the file's cells ([`super::narrow`]); tasks, variants and paper stay the file's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub narrowed: Option<super::narrow::Narrowing>,
}

fn default_gate() -> f64 {
    crate::cmd::replay::DEFAULT_MIN_SUCCESS
}

impl CollectNode {
    /// Path of a collected dataset relative to the sweep's output directory.
    pub fn rel_path(&self) -> PathBuf {
        dataset_rel(short(&self.key))
    }

    /// The dataset file trainings read: `source`, else the collected file under `out`.
    pub fn dataset_path(&self, out: &Path) -> PathBuf {
        match &self.source {
            Some(p) => p.clone(),
            None => out.join(self.rel_path()),
        }
    }

    /// How many demos a training takes from the file: all of a collected one, the first
    /// `n_demos` of an existing one.
    pub fn max_demos(&self) -> Option<usize> {
        self.source.as_ref().map(|_| self.n_demos)
    }
}

impl TrainNode {
    /// Training directory relative to the sweep's output directory.
    pub fn rel_dir(&self) -> PathBuf {
        train_rel(short(&self.key))
    }

    /// Optimisation steps, when the resolved config has a top-level `train_steps`
    /// (used for progress estimates only).
    pub fn train_steps(&self) -> Option<u64> {
        self.config.get("train_steps").and_then(|v| v.as_u64())
    }
}

impl EvalNode {
    /// Job directory relative to the sweep's output directory:
    /// `<task>/<variant>/demos<N>/seed<k>`.
    pub fn rel_dir(&self) -> PathBuf {
        eval_rel(&self.task, &self.variant_slug, self.n_demos, self.seed)
    }
}

impl JobGraph {
    /// The training job of `key`.
    pub fn train(&self, key: &str) -> Option<&TrainNode> {
        self.trains.iter().find(|t| t.key == key)
    }

    /// The collection job of `key`.
    pub fn collect(&self, key: &str) -> Option<&CollectNode> {
        self.collects.iter().find(|c| c.key == key)
    }
}

/// The sweep's `[datasets]` resolved: task id -> (path, file SHA-256). Every entry must name
/// one of the sweep's tasks and an existing file.
fn resolve_datasets(
    cfg: &SweepConfig,
    tasks: &[String],
) -> Result<BTreeMap<String, (PathBuf, String)>, HarnessError> {
    let mut out = BTreeMap::new();
    for (name, path) in &cfg.datasets {
        let field = format!("datasets.{name}");
        let task = resolve_task(&field, name)?;
        if !tasks.contains(&task) {
            return Err(field_err(
                &field,
                name,
                format!("one of the sweep's tasks ({})", tasks.join(", ")),
            ));
        }
        if out.contains_key(&task) {
            return Err(field_err(
                &field,
                name,
                format!("one dataset per task (`{task}` has two)"),
            ));
        }
        if !path.is_file() {
            return Err(field_err(
                &field,
                path.display(),
                "an existing dataset file (paths are relative to the working directory)",
            ));
        }
        let sha = segbench_data::dataset_hash(path)
            .map_err(|e| field_err(&field, path.display(), format!("a readable file ({e})")))?;
        out.insert(task, (path.clone(), sha));
    }
    Ok(out)
}

/// Checks a variant's overrides against its policy before anything runs: every `eval_sets`
/// key must be an inference setting with a valid value (the policy's own serde check, the
/// one its loader applies), and a bare `train_sets` key that is an inference setting is an
/// error pointing to `eval_sets` (it would retrain for what needs no retraining).
fn check_variant_overrides(entry: &PolicyEntry, v: &Variant) -> Result<(), HarnessError> {
    (entry.check_overrides)(&v.profile, &v.eval_sets).map_err(|e| {
        field_err(
            &format!("eval_sets of variant `{}`", v.label),
            e.into_policy_error(&v.policy),
            format!("inference settings of `{}`", v.policy),
        )
    })?;
    for (k, val) in &v.train_sets {
        let as_inference = [(k.clone(), val.clone())];
        if !k.contains('.') && (entry.check_overrides)(&v.profile, &as_inference).is_ok() {
            return Err(field_err(
                &format!("train_sets.{k} of variant `{}`", v.label),
                k,
                format!(
                    "a training setting: `{k}` is an inference setting of `{}`, put it under eval_sets (it needs no retraining)",
                    v.policy
                ),
            ));
        }
    }
    Ok(())
}

/// (policy, profile, training overrides, seed): what a resolved training config depends on.
type ResolveKey = (String, String, Vec<(String, String)>, u64);

/// Expands a validated sweep into its job graph.
pub fn expand(cfg: &SweepConfig) -> Result<JobGraph, HarnessError> {
    cfg.validate_structure()?;
    let tasks = cfg
        .tasks
        .iter()
        .enumerate()
        .map(|(j, t)| resolve_task(&format!("tasks[{j}]"), t))
        .collect::<Result<Vec<_>, _>>()?;
    for (j, t) in tasks.iter().enumerate() {
        if tasks[..j].contains(t) {
            return Err(field_err(
                &format!("tasks[{j}]"),
                &cfg.tasks[j],
                format!("each task once (`{t}` is listed twice)"),
            ));
        }
    }
    let variants = expand_variants(cfg, &tasks)?;
    let datasets = resolve_datasets(cfg, &tasks)?;
    crate::cmd::replay::check_min_success("replay_min_success", cfg.replay_min_success)?;
    let paper = resolve_paper(cfg, &variants)?;

    let mut collects: Vec<CollectNode> = Vec::new();
    let mut trains: Vec<TrainNode> = Vec::new();
    let mut train_index: HashMap<String, usize> = HashMap::new();
    let mut evals = Vec::new();
    // Resolution is per (policy, profile, sets, seed); cache it across tasks and demos.
    let mut resolved: HashMap<ResolveKey, serde_json::Value> = HashMap::new();
    for v in &variants {
        let entry = policies::lookup(&v.policy)
            .map_err(|e| HarnessError::Policy(e.into_policy_error(&v.policy)))?;
        check_variant_overrides(entry, v)?;
        for task in &v.tasks {
            for &n_demos in &v.demos {
                let source = datasets.get(task);
                let ckey = match source {
                    Some((_, sha)) => dataset_key(sha, n_demos),
                    None => collect_key(task, n_demos),
                };
                if !collects.iter().any(|c| c.key == ckey) {
                    collects.push(CollectNode {
                        key: ckey.clone(),
                        task: task.clone(),
                        n_demos,
                        source: source.map(|(p, _)| p.clone()),
                    });
                }
                for &seed in &v.seeds {
                    let rk = (
                        v.policy.clone(),
                        v.profile.clone(),
                        v.train_sets.clone(),
                        seed,
                    );
                    let config = match resolved.get(&rk) {
                        Some(c) => c.clone(),
                        None => {
                            let c = (entry.resolve)(&v.profile, None, &v.train_sets, seed)
                                .map_err(|e| {
                                    field_err(
                                        &format!("train_sets of variant `{}`", v.label),
                                        e.into_policy_error(&v.policy),
                                        format!(
                                            "profile and overrides the `{}` config accepts",
                                            v.policy
                                        ),
                                    )
                                })?;
                            resolved.insert(rk, c.clone());
                            c
                        }
                    };
                    let tkey = train_key(&v.policy, &config, &ckey, seed);
                    match train_index.get(&tkey) {
                        Some(&ti) => {
                            if !trains[ti].variants.contains(&v.label) {
                                trains[ti].variants.push(v.label.clone());
                            }
                        }
                        None => {
                            train_index.insert(tkey.clone(), trains.len());
                            trains.push(TrainNode {
                                key: tkey.clone(),
                                collect_key: ckey.clone(),
                                task: task.clone(),
                                n_demos,
                                policy: v.policy.clone(),
                                profile: v.profile.clone(),
                                sets: v.train_sets.clone(),
                                seed,
                                config,
                                variants: vec![v.label.clone()],
                            });
                        }
                    }
                    evals.push(EvalNode {
                        key: eval_key(&tkey, task, &v.eval_sets, &cfg.eval),
                        train_key: tkey,
                        collect_key: ckey.clone(),
                        task: task.clone(),
                        variant: v.label.clone(),
                        variant_slug: v.slug.clone(),
                        variant_index: v.index,
                        policy: v.policy.clone(),
                        profile: v.profile.clone(),
                        n_demos,
                        seed,
                        train_sets: v.train_sets.clone(),
                        overrides: v.eval_sets.clone(),
                        rollout: cfg.eval.clone(),
                    });
                }
            }
        }
    }
    Ok(JobGraph {
        name: cfg.name.clone(),
        description: cfg.description.clone(),
        tasks,
        rollout: cfg.eval.clone(),
        variants,
        collects,
        trains,
        evals,
        replay_min_success: cfg.replay_min_success,
        paper,
        narrowed: None,
    })
}

/// The sweep's `[paper]` table resolved against its variants, tasks and demo counts.
fn resolve_paper(cfg: &SweepConfig, variants: &[Variant]) -> Result<Vec<PaperCell>, HarnessError> {
    let mut cells = Vec::new();
    for (label, by_task) in &cfg.paper {
        let field = format!("paper.{label}");
        let Some(v) = variants.iter().find(|v| &v.label == label) else {
            let known: Vec<&str> = variants.iter().map(|v| v.label.as_str()).collect();
            return Err(field_err(
                &field,
                label,
                format!("a variant label ({})", known.join(", ")),
            ));
        };
        for (task, by_demos) in by_task {
            let field = format!("{field}.{task}");
            let id = resolve_task(&field, task)?;
            if !v.tasks.contains(&id) {
                return Err(field_err(
                    &field,
                    task,
                    format!("one of the variant's tasks ({})", v.tasks.join(", ")),
                ));
            }
            for (n, &success) in by_demos {
                let field = format!("{field}.{n}");
                let n_demos: usize =
                    n.parse()
                        .ok()
                        .filter(|d| v.demos.contains(d))
                        .ok_or_else(|| {
                            field_err(
                                &field,
                                n,
                                format!("one of the variant's demo counts ({:?})", v.demos),
                            )
                        })?;
                if !(0.0..=1.0).contains(&success) {
                    return Err(field_err(&field, success, "a success fraction in [0, 1]"));
                }
                cells.push(PaperCell {
                    variant: label.clone(),
                    task: id.clone(),
                    n_demos,
                    success,
                });
            }
        }
    }
    Ok(cells)
}

/// Reads, validates and expands a sweep file; returns the graph and the file's text.
pub fn load_sweep(path: &Path) -> Result<(JobGraph, String), HarnessError> {
    let (cfg, text) = config::read(path)?;
    Ok((expand(&cfg)?, text))
}
