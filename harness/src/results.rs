//! The results layout and the typed contents of every results file the harness writes.
//!
//! One place for where things live in a sweep's output directory (and next to a single
//! `segbench train` / `eval`) and for what each JSON file holds: [`TrainInfo`]
//! (`train_info.json`), [`TrainMarker`] (a training job's `job.json`), [`CollectMarker`]
//! (`data/<key>.json`), [`ResolvedConfig`] (`resolved_config.json`), [`EvalInfo`]
//! (`eval_info.json`, with the [`SweepJob`] block a sweep adds) and the plan (the expanded
//! [`JobGraph`]). Everything is written with [`write_result`] / [`write_plan`] and read back
//! with [`read_result`] / [`read_plan`], so a missing or renamed field is an error naming
//! the file and the field, never a silent default. Results files keep the byte format they
//! have always had: object keys sorted at every depth (serde_json's map, which is how the
//! `json!` literals that used to build them came out), pretty-printed; the plan keeps the
//! graph's field order. [`load_results`] reads a whole sweep tree for the table, the plots
//! and the regression check.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::{Deserialize, Deserializer, Serialize};

use segbench_core::EpisodeRecord;
use segbench_data::robomimic::{DatasetFormat, ImportReport};

use crate::atomic::write_json_atomic;
use crate::error::HarnessError;
use crate::rollout::{success_rate, RolloutConfig};
use crate::sweep::graph::JobGraph;

/// The expanded job graph, at the top of a sweep's output directory.
pub const PLAN: &str = "plan.json";
/// The copy of the sweep file, at the top of the output directory.
pub const SWEEP_COPY: &str = "sweep.toml";
/// Directory of collected datasets (`<key>.hdf5` and its `<key>.json` marker).
pub const DATA_DIR: &str = "data";
/// Directory of training jobs (`<key>/`).
pub const TRAIN_DIR: &str = "train";
/// Directory of `segbench plot`'s figures.
pub const PLOTS_DIR: &str = "plots";
/// Weights file of a training directory (its sidecar is `model.json`).
pub const WEIGHTS: &str = "model.safetensors";
/// A training's [`TrainInfo`].
pub const TRAIN_INFO: &str = "train_info.json";
/// A sweep training's [`TrainMarker`], written last: the "finished" marker.
pub const TRAIN_MARKER: &str = "job.json";
/// Per-sample reconstruction RMSE CSV inside a training directory.
pub const RECON_CSV: &str = "recon.csv";
/// An evaluation's [`EvalInfo`] (in a sweep, its finished marker).
pub const EVAL_INFO: &str = "eval_info.json";
/// A sweep evaluation's [`ResolvedConfig`], written before its eval_info.json.
pub const RESOLVED_CONFIG: &str = "resolved_config.json";
/// The table files of `segbench table`: Markdown, paper-shaped CSV, every statistic.
pub const TABLE_FILES: [&str; 3] = ["table.md", "table.csv", "cells.csv"];
/// The comparison report `segbench regress` writes into the sweep's output directory.
pub const REGRESS_REPORT: &str = "regress.md";

/// A collected dataset, relative to the sweep's output directory (`short_key`: the first 16
/// hex digits of its key).
pub fn dataset_rel(short_key: &str) -> PathBuf {
    Path::new(DATA_DIR).join(format!("{short_key}.hdf5"))
}

/// The [`CollectMarker`] next to a collected dataset.
pub fn collect_marker_path(dataset: &Path) -> PathBuf {
    dataset.with_extension("json")
}

/// The paper's success rate for one table cell (a sweep's `[paper]` entry, resolved).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PaperCell {
    /// Variant label.
    pub variant: String,
    /// Resolved task id.
    pub task: String,
    /// Demo count.
    pub n_demos: usize,
    /// Success fraction the paper reports.
    pub success: f64,
}

/// The replay gate's report of a sweep dataset (`data/<key>.replay.json`): a
/// [`crate::cmd::replay::ReplayReport`].
pub fn replay_report_path(dataset: &Path) -> PathBuf {
    dataset.with_extension("replay.json")
}

/// A training directory, relative to the sweep's output directory.
pub fn train_rel(short_key: &str) -> PathBuf {
    Path::new(TRAIN_DIR).join(short_key)
}

/// An evaluation's job directory, relative to the sweep's output directory:
/// `<task>/<variant>/demos<N>/seed<k>`.
pub fn eval_rel(task: &str, variant_slug: &str, n_demos: usize, seed: u64) -> PathBuf {
    Path::new(task)
        .join(variant_slug)
        .join(format!("demos{n_demos}"))
        .join(format!("seed{seed}"))
}

/// Weights file inside a training output directory.
pub fn weights_path(dir: &Path) -> PathBuf {
    dir.join(WEIGHTS)
}

fn format_err(path: &Path, message: impl ToString) -> HarnessError {
    HarnessError::Format {
        path: path.display().to_string(),
        message: message.to_string(),
    }
}

/// Reads a results file as `T`; a missing, renamed or mistyped field is an error naming the
/// file and the field.
pub fn read_result<T: DeserializeOwned>(path: &Path) -> Result<T, HarnessError> {
    let text = std::fs::read_to_string(path).map_err(|source| HarnessError::Io {
        path: path.display().to_string(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| format_err(path, e))
}

/// Writes a results file atomically: pretty JSON with object keys sorted at every depth.
pub fn write_result<T: Serialize>(path: &Path, value: &T) -> Result<(), HarnessError> {
    let v = serde_json::to_value(value).map_err(|e| format_err(path, e))?;
    write_json_atomic(path, &v)
}

/// Writes the plan (the expanded graph, fields in declaration order) into `out`.
pub fn write_plan(out: &Path, graph: &JobGraph) -> Result<(), HarnessError> {
    write_json_atomic(&out.join(PLAN), graph)
}

/// The plan of a sweep's output directory (None when it has none).
pub fn read_plan(root: &Path) -> Result<Option<JobGraph>, HarnessError> {
    let path = root.join(PLAN);
    path.is_file().then(|| read_result(&path)).transpose()
}

/// Deserialises a struct whose type fills missing fields with defaults (a config type such
/// as [`RolloutConfig`]) but requires every field to be present, as a results file must.
pub(crate) fn all_fields<'de, D, T>(d: D) -> Result<T, D::Error>
where
    D: Deserializer<'de>,
    T: Default + Serialize + DeserializeOwned,
{
    use serde::de::Error;
    let given = serde_json::Map::<String, serde_json::Value>::deserialize(d)?;
    let expected = serde_json::to_value(T::default()).map_err(D::Error::custom)?;
    if let Some(fields) = expected.as_object() {
        if let Some(k) = fields.keys().find(|k| !given.contains_key(*k)) {
            return Err(D::Error::custom(format!("missing field `{k}`")));
        }
    }
    serde_json::from_value(serde_json::Value::Object(given)).map_err(D::Error::custom)
}

/// `train_info.json`: what `segbench train` did, with the fully resolved config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainInfo {
    /// Policy registry name.
    pub policy: String,
    /// Task id (the dataset's, else `--task`, else `unknown`).
    pub task: String,
    /// Demo file as given.
    pub demos: String,
    /// segbench's own demo file or a converted robomimic one.
    pub dataset_format: DatasetFormat,
    /// The robomimic conversion (null for segbench files).
    pub import: Option<ImportReport>,
    /// Demos trained on.
    pub num_demos: usize,
    /// SHA-256 of the demo file.
    pub dataset_sha256: String,
    /// Training seed.
    pub seed: u64,
    /// Hyperparameter profile.
    pub profile: String,
    /// The policy's resolved training config.
    pub config: serde_json::Value,
    /// The policy's training summary (final loss, sample count, statistics).
    pub summary: serde_json::Value,
    /// Training wall time in seconds.
    pub train_s: f64,
    /// Weights file written.
    pub weights: String,
    /// The learning curve: the mean loss of every reporting window (1/50 of the run), as
    /// the trainer reported it. Empty in files written before it existed.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub loss_curve: Vec<LossPoint>,
}

/// One point of a learning curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LossPoint {
    /// Optimisation steps done.
    pub step: u64,
    /// Mean training loss over the window ending at `step`.
    pub loss: f32,
}

/// `job.json`: a sweep training job's finished marker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainMarker {
    /// Training key (hex SHA-256).
    pub key: String,
    /// Key of the dataset it trained on.
    pub collect_key: String,
    /// Task id.
    pub task: String,
    /// Demo count.
    pub n_demos: usize,
    /// Policy registry name.
    pub policy: String,
    /// Hyperparameter profile.
    pub profile: String,
    /// Training-time overrides.
    pub sets: BTreeMap<String, String>,
    /// Training seed.
    pub seed: u64,
    /// Labels of the variants evaluating the model.
    pub variants: Vec<String>,
    /// The resolved config the key hashes.
    pub config: serde_json::Value,
    /// Whether the trainer resolved a different config than the hashed one.
    pub config_mismatch: bool,
    /// The trainer's summary ([`TrainInfo::summary`]).
    pub summary: serde_json::Value,
    /// Wall time of the job in seconds.
    pub train_s: f64,
}

/// `data/<key>.json`: a collected dataset's provenance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CollectMarker {
    /// Collection key (hex SHA-256).
    pub key: String,
    /// Resolved task id.
    pub task: String,
    /// Demos kept.
    pub n_demos: usize,
    /// Episodes run.
    pub attempts: usize,
    /// Env seeds of the kept demos, in file order.
    pub demo_seeds: Vec<u64>,
    /// How demo seeds are drawn.
    pub seed_scheme: String,
}

/// The `sweep_job` block: which sweep cell an evaluation is, with its keys and directories.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepJob {
    /// Sweep name.
    pub sweep: String,
    /// Variant label.
    pub variant: String,
    /// Variant position in the sweep.
    pub variant_index: usize,
    /// Resolved task id.
    pub task: String,
    /// Demo count.
    pub n_demos: usize,
    /// Training seed.
    pub seed: u64,
    /// Policy registry name.
    pub policy: String,
    /// Hyperparameter profile.
    pub profile: String,
    /// Training-time overrides of the model.
    pub train_sets: BTreeMap<String, String>,
    /// Inference-time overrides.
    pub eval_sets: BTreeMap<String, String>,
    /// Evaluation key (hex SHA-256).
    pub eval_key: String,
    /// Training key of the model.
    pub train_key: String,
    /// Key of the model's dataset.
    pub collect_key: String,
    /// Job directory relative to the sweep root.
    pub job_dir: String,
    /// Training directory relative to the sweep root.
    pub train_dir: String,
}

/// `resolved_config.json`: everything an evaluation of a sweep ran with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResolvedConfig {
    /// Which cell.
    pub sweep_job: SweepJob,
    /// The model's resolved training config.
    pub train_config: serde_json::Value,
    /// Inference overrides.
    pub overrides: BTreeMap<String, String>,
    /// Rollout settings.
    #[serde(deserialize_with = "all_fields")]
    pub rollout: RolloutConfig,
}

/// The `aggregated` block of an [`EvalInfo`] (LeRobot's names).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Aggregated {
    /// Successful fraction of the episodes.
    pub success_rate: f64,
    /// The same in percent.
    pub pc_success: f64,
    /// Episodes run.
    pub n_episodes: usize,
    /// Mean episode return.
    pub avg_sum_reward: f64,
    /// Mean control steps per episode.
    pub avg_steps: f64,
    /// Mean per-step policy latency in milliseconds.
    pub mean_latency_ms: f64,
    /// Evaluation wall time in seconds.
    pub eval_s: f64,
    /// The same per episode.
    pub eval_ep_s: f64,
    /// Per-policy counters summed over the episodes (SegDiff: DTE branches).
    pub counters: BTreeMap<String, f64>,
}

impl Aggregated {
    /// The aggregate of `records`, which took `eval_s` seconds.
    pub fn of(records: &[EpisodeRecord], eval_s: f64) -> Self {
        let n = records.len().max(1) as f64;
        let mean = |f: fn(&EpisodeRecord) -> f64| records.iter().map(f).sum::<f64>() / n;
        let rate = success_rate(records);
        let mut counters = BTreeMap::<String, f64>::new();
        for r in records {
            for (k, v) in &r.counters {
                *counters.entry(k.clone()).or_default() += v;
            }
        }
        Aggregated {
            success_rate: rate,
            pc_success: 100.0 * rate,
            n_episodes: records.len(),
            avg_sum_reward: mean(|r| f64::from(r.episode_return)),
            avg_steps: mean(|r| r.steps as f64),
            mean_latency_ms: mean(|r| r.mean_latency_ms),
            eval_s,
            eval_ep_s: eval_s / n,
            counters,
        }
    }
}

/// `eval_info.json`: one evaluation, LeRobot-style (`per_episode` and `aggregated`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalInfo {
    /// Task id.
    pub task: String,
    /// The loaded policy's name.
    pub policy: String,
    /// Weights file evaluated.
    pub checkpoint: String,
    /// Inference overrides.
    pub overrides: BTreeMap<String, String>,
    /// Rollout settings.
    #[serde(deserialize_with = "all_fields")]
    pub rollout: RolloutConfig,
    /// Every episode, by episode index.
    pub per_episode: Vec<EpisodeRecord>,
    /// The aggregate.
    pub aggregated: Aggregated,
    /// The sweep cell (only in a sweep's results).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sweep_job: Option<SweepJob>,
    /// What the policy resolved at load (`Policy::info`; SegDiff: `delta`,
    /// `delta_statistic`, and the reconstruction measurement it came from: IS / SS, sample
    /// count, `source` checkpoint / cache / computed). Absent for policies with nothing.
    #[serde(default, skip_serializing_if = "serde_json::Value::is_null")]
    pub policy_info: serde_json::Value,
}

impl EvalInfo {
    /// Successful episodes.
    pub fn successes(&self) -> usize {
        self.per_episode.iter().filter(|e| e.success).count()
    }
}

/// One finished evaluation of a sweep, as the table, plots and regression check see it.
#[derive(Debug, Clone)]
pub struct EvalRecord {
    /// Which cell (its `sweep_job` block).
    pub job: SweepJob,
    /// Successful episodes.
    pub successes: usize,
    /// Episodes run.
    pub episodes: usize,
    /// Job directory relative to the sweep root.
    pub dir: PathBuf,
    /// The model's resolved training config (from resolved_config.json).
    pub train_config: serde_json::Value,
}

impl EvalRecord {
    /// Success fraction.
    pub fn rate(&self) -> f64 {
        if self.episodes == 0 {
            0.0
        } else {
            self.successes as f64 / self.episodes as f64
        }
    }
}

/// A sweep's results as read from disk.
#[derive(Debug, Clone, Default)]
pub struct SweepResults {
    /// Every evaluation found.
    pub records: Vec<EvalRecord>,
    /// The paper's numbers for some cells (the sweep's `[paper]` table, from plan.json).
    pub paper: Vec<PaperCell>,
    /// Task order (from plan.json, else first appearance).
    pub tasks: Vec<String>,
    /// Variant order (from plan.json, else first appearance).
    pub variants: Vec<String>,
    /// Files that were skipped, with the reason.
    pub skipped: Vec<String>,
}

/// Every `name` file below `dir`, sorted; the top-level training, data and plot
/// directories hold no evaluations and are not entered.
fn find_files(
    root: &Path,
    dir: &Path,
    name: &str,
    out: &mut Vec<PathBuf>,
) -> Result<(), HarnessError> {
    let rd = std::fs::read_dir(dir).map_err(|source| HarnessError::Io {
        path: dir.display().to_string(),
        source,
    })?;
    let mut entries: Vec<_> = rd.filter_map(|e| e.ok()).map(|e| e.path()).collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            let top = dir == root;
            let n = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            if top && [TRAIN_DIR, DATA_DIR, PLOTS_DIR].contains(&n) {
                continue;
            }
            find_files(root, &p, name, out)?;
        } else if p.file_name().and_then(|n| n.to_str()) == Some(name) {
            out.push(p);
        }
    }
    Ok(())
}

/// Reads one eval_info.json of a sweep with its resolved_config.json (None when it has no
/// `sweep_job` block: `segbench eval` wrote it, not a sweep).
pub fn parse_record(root: &Path, path: &Path) -> Result<Option<EvalRecord>, HarnessError> {
    let info: EvalInfo = read_result(path)?;
    let successes = info.successes();
    let Some(job) = info.sweep_job else {
        return Ok(None);
    };
    let dir = path.parent().unwrap_or(root);
    let resolved: ResolvedConfig = read_result(&dir.join(RESOLVED_CONFIG))?;
    Ok(Some(EvalRecord {
        job,
        successes,
        episodes: info.per_episode.len(),
        dir: dir.strip_prefix(root).unwrap_or(dir).to_path_buf(),
        train_config: resolved.train_config,
    }))
}

/// Reads every evaluation under a sweep's output directory.
pub fn load_results(root: &Path) -> Result<SweepResults, HarnessError> {
    if !root.is_dir() {
        return Err(HarnessError::Invalid {
            what: "results directory".into(),
            value: root.display().to_string(),
            accepted: "an existing directory written by `segbench sweep`".into(),
        });
    }
    let mut files = Vec::new();
    find_files(root, root, EVAL_INFO, &mut files)?;
    let mut res = SweepResults::default();
    for f in &files {
        match parse_record(root, f)? {
            Some(r) => res.records.push(r),
            None => res.skipped.push(format!(
                "{}: no `sweep_job` block (not written by a sweep)",
                f.display()
            )),
        }
    }
    if let Some(plan) = read_plan(root)? {
        res.tasks = plan.tasks;
        res.paper = plan.paper;
        res.variants = plan.variants.into_iter().map(|v| v.label).collect();
    }
    // Anything not in the plan (an older plan, a merged directory) goes last, in order seen.
    let mut by_index: Vec<(usize, String)> = Vec::new();
    for r in &res.records {
        if !res.tasks.contains(&r.job.task) {
            res.tasks.push(r.job.task.clone());
        }
        let v = &r.job.variant;
        if !res.variants.contains(v) && !by_index.iter().any(|(_, l)| l == v) {
            by_index.push((r.job.variant_index, v.clone()));
        }
    }
    by_index.sort();
    res.variants.extend(by_index.into_iter().map(|(_, l)| l));
    Ok(res)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_files_name_the_missing_field() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join(RESOLVED_CONFIG);
        let job = serde_json::json!({
            "sweep": "s", "variant": "v", "variant_index": 0, "task": "t", "n_demos": 1,
            "seed": 0, "policy": "p", "profile": "quick", "train_sets": {}, "eval_sets": {},
            "eval_key": "e", "train_key": "k", "collect_key": "c", "job_dir": "j",
            "train_dir": "d",
        });
        let v = serde_json::json!({
            "sweep_job": job, "train_config": {}, "overrides": {},
            "rollout": RolloutConfig::default(),
        });
        write_result(&p, &v).unwrap();
        let r: ResolvedConfig = read_result(&p).unwrap();
        assert_eq!(r.rollout, RolloutConfig::default());
        // Written back, the typed file is the same bytes.
        let before = std::fs::read(&p).unwrap();
        write_result(&p, &r).unwrap();
        assert_eq!(before, std::fs::read(&p).unwrap());
        for (block, field) in [("rollout", "n_envs"), ("sweep_job", "train_dir")] {
            let mut bad = v.clone();
            bad[block].as_object_mut().unwrap().remove(field);
            write_result(&p, &bad).unwrap();
            let e = read_result::<ResolvedConfig>(&p).unwrap_err().to_string();
            assert!(
                e.contains(RESOLVED_CONFIG) && e.contains(&format!("`{field}`")),
                "{e}"
            );
        }
    }
}
