//! Expansion of a sweep into its content-addressed job graph: collect -> train -> eval.
//!
//! Every job's key is the SHA-256 of everything that determines its output, serialised as
//! canonical JSON (object keys sorted): a collection hashes the task id, the demo count and
//! the demo-seed scheme; a training job hashes the policy, the fully resolved training config
//! (profile + overrides, as the policy registry resolves it, training seed included), the
//! dataset's key and the seed; an evaluation hashes its training key, the task, the sorted
//! inference overrides and the rollout settings. Variants that differ only at inference
//! time therefore resolve to the same training key and share one trained model, and any
//! change to a training field gives a new key and a new model.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use serde::Serialize;
use sha2::{Digest, Sha256};

use segbench_envs::registry as envs;
use segbench_policies::registry as policies;

use super::config::{self, field_err, value_string, SweepConfig, DEFAULT_POLICY, DEFAULT_PROFILE};
use crate::error::HarnessError;
use crate::rollout::RolloutConfig;

/// Version of the key schemes; bump when what a key covers changes.
pub const KEY_VERSION: u32 = 1;

/// How demo seeds are drawn (part of the collection key): DESIGN.md "Seeds".
pub const DEMO_SEED_SCHEME: &str =
    "attempt i resets with env seed i from 0; successful episodes kept";

/// One expanded variant (a table row).
#[derive(Debug, Clone, Serialize)]
pub struct Variant {
    /// Position in the sweep (table row order).
    pub index: usize,
    /// Row label.
    pub label: String,
    /// File-system-safe form of the label (job directory component).
    pub slug: String,
    /// Policy registry name.
    pub policy: String,
    /// Hyperparameter profile.
    pub profile: String,
    /// Training-time overrides, sorted by key.
    pub train_sets: Vec<(String, String)>,
    /// Inference-time overrides, sorted by key.
    pub eval_sets: Vec<(String, String)>,
    /// Resolved task ids.
    pub tasks: Vec<String>,
    /// Demo counts.
    pub demos: Vec<usize>,
    /// Training seeds.
    pub seeds: Vec<u64>,
}

/// A demo collection job, or (with `source`) an existing dataset the sweep reads instead.
#[derive(Debug, Clone, Serialize)]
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
#[derive(Debug, Clone, Serialize)]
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
#[derive(Debug, Clone, Serialize)]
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
    pub rollout: RolloutConfig,
}

/// The expanded sweep.
#[derive(Debug, Clone, Serialize)]
pub struct JobGraph {
    /// Sweep name.
    pub name: String,
    /// Sweep description.
    pub description: String,
    /// Resolved task ids, in table column order.
    pub tasks: Vec<String>,
    /// Rollout settings of every evaluation.
    pub rollout: RolloutConfig,
    /// Variants, in table row order.
    pub variants: Vec<Variant>,
    /// Collections, deduplicated by key.
    pub collects: Vec<CollectNode>,
    /// Trainings, deduplicated by key, in first-use order.
    pub trains: Vec<TrainNode>,
    /// Evaluations, ordered by variant, task, demo count, seed.
    pub evals: Vec<EvalNode>,
}

/// The first 16 hex digits of a key: the on-disk name of keyed artifacts.
pub fn short(key: &str) -> &str {
    &key[..key.len().min(16)]
}

impl CollectNode {
    /// Path of a collected dataset relative to the sweep's output directory.
    pub fn rel_path(&self) -> PathBuf {
        Path::new("data").join(format!("{}.hdf5", short(&self.key)))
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
        Path::new("train").join(short(&self.key))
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
        Path::new(&self.task)
            .join(&self.variant_slug)
            .join(format!("demos{}", self.n_demos))
            .join(format!("seed{}", self.seed))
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

/// Canonical JSON: object keys sorted at every depth, no whitespace.
pub fn canonical_json(v: &serde_json::Value) -> String {
    fn sorted(v: &serde_json::Value) -> serde_json::Value {
        match v {
            serde_json::Value::Object(m) => {
                let mut keys: Vec<&String> = m.keys().collect();
                keys.sort();
                let mut out = serde_json::Map::new();
                for k in keys {
                    out.insert(k.clone(), sorted(&m[k]));
                }
                serde_json::Value::Object(out)
            }
            serde_json::Value::Array(a) => serde_json::Value::Array(a.iter().map(sorted).collect()),
            other => other.clone(),
        }
    }
    sorted(v).to_string()
}

/// Hex SHA-256 of the canonical JSON of `v`.
pub fn hash_json(v: &serde_json::Value) -> String {
    hex::encode(Sha256::digest(canonical_json(v).as_bytes()))
}

/// Key of a demo collection.
pub fn collect_key(task: &str, n_demos: usize) -> String {
    hash_json(&serde_json::json!({
        "v": KEY_VERSION,
        "kind": "collect",
        "task": task,
        "n_demos": n_demos,
        "seeds": DEMO_SEED_SCHEME,
    }))
}

/// Key of `n_demos` demos taken from an existing dataset whose file has SHA-256 `file_sha256`
/// (the content, not the path: a moved file keeps its key, an edited one gets a new key).
pub fn dataset_key(file_sha256: &str, n_demos: usize) -> String {
    hash_json(&serde_json::json!({
        "v": KEY_VERSION,
        "kind": "dataset",
        "sha256": file_sha256,
        "n_demos": n_demos,
    }))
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
        let sha = segbench_core::dataset::dataset_hash(path)
            .map_err(|e| field_err(&field, path.display(), format!("a readable file ({e})")))?;
        out.insert(task, (path.clone(), sha));
    }
    Ok(out)
}

/// Key of a training job.
pub fn train_key(policy: &str, config: &serde_json::Value, dataset_key: &str, seed: u64) -> String {
    hash_json(&serde_json::json!({
        "v": KEY_VERSION,
        "kind": "train",
        "policy": policy,
        "config": config,
        "dataset": dataset_key,
        "seed": seed,
    }))
}

/// Key of an evaluation job (overrides are sorted here, whatever order they come in).
pub fn eval_key(
    train_key: &str,
    task: &str,
    overrides: &[(String, String)],
    rollout: &RolloutConfig,
) -> String {
    let mut o = overrides.to_vec();
    o.sort();
    hash_json(&serde_json::json!({
        "v": KEY_VERSION,
        "kind": "eval",
        "train": train_key,
        "task": task,
        "overrides": o,
        "rollout": rollout,
    }))
}

/// A label as a directory name: letters, digits, `-`, `_`, `.`, `=`, `+` kept, the
/// paper's Greek letters spelled out, runs of anything else become one `_`.
pub fn slugify(label: &str) -> String {
    let mut s = String::new();
    for c in label.trim().chars() {
        // The paper's symbols, spelled out so the directory names stay ASCII.
        let word = match c {
            'δ' | 'Δ' => Some("delta"),
            'η' => Some("eta"),
            '×' => Some("x"),
            _ => None,
        };
        if let Some(w) = word {
            s.push_str(w);
        } else if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.' | '=' | '+') {
            s.push(c);
        } else if !s.ends_with('_') {
            s.push('_');
        }
    }
    let s = s.trim_matches('_').to_string();
    if s.is_empty() || s == "." || s == ".." {
        "variant".to_string()
    } else {
        s
    }
}

/// Resolves a task id, naming the sweep field on failure. `python:` plug-in ids pass as given.
fn resolve_task(field: &str, id: &str) -> Result<String, HarnessError> {
    if segbench_envs::python::is_plugin_id(id) {
        return Ok(id.to_string());
    }
    envs::lookup(id).map(|e| e.id.to_string()).map_err(|_| {
        field_err(
            field,
            id,
            format!(
                "a registered task id or bare name: {}",
                envs::task_ids().join(", ")
            ),
        )
    })
}

fn check_policy(field: &str, name: &str) -> Result<(), HarnessError> {
    policies::lookup(name).map(|_| ()).map_err(|_| {
        field_err(
            field,
            name,
            format!(
                "a registered policy: {}",
                policies::policy_names().join(", ")
            ),
        )
    })
}

/// Whether `key` names a field of a resolved config: a dotted path from the root, or a
/// plain name present at any depth (inference settings live under `inference.` for
/// SegDiff; other policies may nest them elsewhere).
fn config_has_key(config: &serde_json::Value, key: &str) -> bool {
    if key.contains('.') {
        let mut cur = config;
        for p in key.split('.') {
            match cur.get(p) {
                Some(v) => cur = v,
                None => return false,
            }
        }
        return true;
    }
    fn anywhere(v: &serde_json::Value, key: &str) -> bool {
        match v {
            serde_json::Value::Object(m) => {
                m.contains_key(key) || m.values().any(|c| anywhere(c, key))
            }
            _ => false,
        }
    }
    anywhere(config, key)
}

/// Leaf-ish keys to suggest for an unknown inference override.
fn inference_keys(config: &serde_json::Value) -> String {
    let obj = config
        .get("inference")
        .and_then(|v| v.as_object())
        .or_else(|| config.as_object());
    obj.map(|m| m.keys().cloned().collect::<Vec<_>>().join(", "))
        .unwrap_or_default()
}

/// Fills `{key}` placeholders of a label template; axes without a placeholder are appended.
fn fill_label(template: &str, axes: &[(String, String)], n_combos: usize) -> String {
    let mut label = template.to_string();
    let mut rest = Vec::new();
    for (k, v) in axes {
        let ph = format!("{{{k}}}");
        if label.contains(&ph) {
            label = label.replace(&ph, v);
        } else if n_combos > 1 {
            rest.push(format!("{k}={v}"));
        }
    }
    if !rest.is_empty() {
        label = format!("{label} [{}]", rest.join(", "));
    }
    label
}

/// One grid axis: which override table, the key, the field name and the value strings.
struct Axis {
    train: bool,
    key: String,
    values: Vec<String>,
}

/// Expands the variants of a sweep (grid axes, defaults, policies), checking each field.
pub fn expand_variants(cfg: &SweepConfig, tasks: &[String]) -> Result<Vec<Variant>, HarnessError> {
    for name in cfg.defaults.keys() {
        check_policy(&format!("defaults.{name}"), name)?;
    }
    let mut out: Vec<Variant> = Vec::new();
    // Which sweep field each variant came from, for error messages.
    let mut origin: Vec<usize> = Vec::new();
    for (i, spec) in cfg.variants.iter().enumerate() {
        let f = |name: &str| format!("variant[{i}].{name}");
        let policy = spec
            .policy
            .clone()
            .unwrap_or_else(|| DEFAULT_POLICY.to_string());
        check_policy(&f("policy"), &policy)?;
        let defaults = cfg.defaults.get(&policy).cloned().unwrap_or_default();
        let profile = spec
            .profile
            .clone()
            .or(defaults.profile.clone())
            .unwrap_or_else(|| DEFAULT_PROFILE.to_string());
        let mut train_base = BTreeMap::new();
        for (k, v) in &defaults.train_sets {
            train_base.insert(
                k.clone(),
                value_string(&format!("defaults.{policy}.train_sets.{k}"), v)?,
            );
        }
        for (k, v) in &spec.train_sets {
            train_base.insert(k.clone(), value_string(&f(&format!("train_sets.{k}")), v)?);
        }
        let mut eval_base = BTreeMap::new();
        for (k, v) in &defaults.eval_sets {
            eval_base.insert(
                k.clone(),
                value_string(&format!("defaults.{policy}.eval_sets.{k}"), v)?,
            );
        }
        for (k, v) in &spec.eval_sets {
            eval_base.insert(k.clone(), value_string(&f(&format!("eval_sets.{k}")), v)?);
        }
        let mut axes = Vec::new();
        for (train, grid, name) in [
            (true, &spec.train_grid, "train_grid"),
            (false, &spec.eval_grid, "eval_grid"),
        ] {
            for (k, vals) in grid {
                let values = vals
                    .iter()
                    .enumerate()
                    .map(|(j, v)| value_string(&f(&format!("{name}.{k}[{j}]")), v))
                    .collect::<Result<Vec<_>, _>>()?;
                axes.push(Axis {
                    train,
                    key: k.clone(),
                    values,
                });
            }
        }
        let v_tasks = match &spec.tasks {
            Some(list) => {
                let mut r = Vec::new();
                for (j, t) in list.iter().enumerate() {
                    let id = resolve_task(&f(&format!("tasks[{j}]")), t)?;
                    if !tasks.contains(&id) {
                        return Err(field_err(
                            &f(&format!("tasks[{j}]")),
                            t,
                            format!("one of the sweep's tasks: {}", tasks.join(", ")),
                        ));
                    }
                    r.push(id);
                }
                r
            }
            None => tasks.to_vec(),
        };
        let demos = spec.demos.clone().unwrap_or_else(|| cfg.demos.clone());
        let seeds = spec.seeds.clone().unwrap_or_else(|| cfg.seeds.clone());
        let n_combos: usize = axes.iter().map(|a| a.values.len()).product();
        for combo in 0..n_combos {
            // Mixed-radix decoding of the combination index; the last axis varies fastest.
            let mut rem = combo;
            let mut picked = vec![0usize; axes.len()];
            for (j, a) in axes.iter().enumerate().rev() {
                picked[j] = rem % a.values.len();
                rem /= a.values.len();
            }
            let mut train_sets = train_base.clone();
            let mut eval_sets = eval_base.clone();
            let mut filled = Vec::new();
            for (a, &p) in axes.iter().zip(&picked) {
                let v = a.values[p].clone();
                filled.push((a.key.clone(), v.clone()));
                if a.train {
                    train_sets.insert(a.key.clone(), v);
                } else {
                    eval_sets.insert(a.key.clone(), v);
                }
            }
            let label = fill_label(&spec.label, &filled, n_combos);
            out.push(Variant {
                index: out.len(),
                slug: slugify(&label),
                label,
                policy: policy.clone(),
                profile: profile.clone(),
                train_sets: train_sets.into_iter().collect(),
                eval_sets: eval_sets.into_iter().collect(),
                tasks: v_tasks.clone(),
                demos: demos.clone(),
                seeds: seeds.clone(),
            });
            origin.push(i);
        }
    }
    for (a, va) in out.iter().enumerate() {
        for vb in &out[..a] {
            if va.label == vb.label {
                return Err(field_err(
                    &format!("variant[{}].label", origin[a]),
                    &va.label,
                    "a label used by no other variant",
                ));
            }
            if va.slug == vb.slug {
                return Err(field_err(
                    &format!("variant[{}].label", origin[a]),
                    &va.label,
                    format!(
                        "a label whose directory name `{}` differs from that of `{}`",
                        va.slug, vb.label
                    ),
                ));
            }
        }
    }
    Ok(out)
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

    let mut collects: Vec<CollectNode> = Vec::new();
    let mut trains: Vec<TrainNode> = Vec::new();
    let mut train_index: HashMap<String, usize> = HashMap::new();
    let mut evals = Vec::new();
    // Resolution is per (policy, profile, sets, seed); cache it across tasks and demos.
    let mut resolved: HashMap<ResolveKey, serde_json::Value> = HashMap::new();
    for v in &variants {
        let entry = policies::lookup(&v.policy)
            .map_err(|e| HarnessError::Policy(e.into_policy_error(&v.policy)))?;
        let mut checked_overrides = false;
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
                    if !checked_overrides {
                        for (k, _) in &v.eval_sets {
                            if !config_has_key(&config, k) {
                                return Err(field_err(
                                    &format!("eval_sets.{k} of variant `{}`", v.label),
                                    k,
                                    format!(
                                        "an inference setting of `{}` ({})",
                                        v.policy,
                                        inference_keys(&config)
                                    ),
                                ));
                            }
                        }
                        checked_overrides = true;
                    }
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
    })
}

/// Reads, validates and expands a sweep file; returns the graph and the file's text.
pub fn load_sweep(path: &Path) -> Result<(JobGraph, String), HarnessError> {
    let (cfg, text) = config::read(path)?;
    Ok((expand(&cfg)?, text))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slugs_and_labels() {
        assert_eq!(slugify("L=10 (w/o DTE)"), "L=10_w_o_DTE");
        assert_eq!(slugify("δ=p99"), "delta=p99");
        assert_eq!(slugify("η = 0.5"), "eta_=_0.5");
        assert_eq!(slugify("///"), "variant");
        let axes = vec![
            ("eta".to_string(), "0.5".to_string()),
            ("mode".to_string(), "rand".to_string()),
        ];
        assert_eq!(fill_label("eta={eta}", &axes, 4), "eta=0.5 [mode=rand]");
        assert_eq!(fill_label("x", &axes[..0], 1), "x");
    }

    #[test]
    fn canonical_json_sorts_keys() {
        let a = serde_json::json!({"b": 1, "a": {"d": [1, {"z": 0, "y": 1}], "c": 2}});
        assert_eq!(
            canonical_json(&a),
            r#"{"a":{"c":2,"d":[1,{"y":1,"z":0}]},"b":1}"#
        );
    }

    #[test]
    fn eval_key_ignores_override_order() {
        let r = RolloutConfig::default();
        let a = vec![
            ("eta".to_string(), "0".to_string()),
            ("mode".to_string(), "dte".to_string()),
        ];
        let b = vec![a[1].clone(), a[0].clone()];
        assert_eq!(eval_key("t", "x", &a, &r), eval_key("t", "x", &b, &r));
        assert_ne!(eval_key("t", "x", &a, &r), eval_key("t", "x", &a[..1], &r));
    }
}
