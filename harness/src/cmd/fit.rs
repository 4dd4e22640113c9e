//! `segbench fit`: a checkpoint's sampling fit on demonstrations (`segbench_policies::fit`).
//!
//! For each checkpoint, samples from fresh seeded noise under demonstration observations
//! are compared with the policy's own training targets built from the same frames (SegDiff:
//! the keypose and trajectory errors in millimetres and degrees). The demos are the model's
//! training set by default (`train_info.json` beside the weights), or any file of the same
//! task (`--demos`, e.g. demos collected from unseen seeds); the report records which, and
//! whether the file is the training set. Every checkpoint, its policy's probe and its demos
//! are checked before the first measurement (each demo file read once); the table goes to
//! stdout and `--out` writes the typed reports ([`FitInfo`], a JSON list) atomically.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use segbench_data::dataset_hash;
use segbench_policies::fit::{FitReport, FitRequest};
use segbench_policies::registry;
use segbench_policies::samples::TrainEpisode;

use crate::atomic::check_new_output;
use crate::checkpoint::{Checkpoint, TrainDemos};
use crate::cmd::train::{dataset_task, load_episodes};
use crate::error::{policy_err, HarnessError};
use crate::results::write_result;

/// One checkpoint's measured fit (an element of `--out`'s list).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitInfo {
    /// Weights measured.
    pub checkpoint: String,
    /// Task of the checkpoint.
    pub task: String,
    /// Demo file the samples were built from.
    pub demos: String,
    /// Demos of the file used (its first ones).
    pub num_demos: usize,
    /// Whether the file is the model's training set (its SHA-256 against the sidecar's).
    pub training_set: bool,
    /// The measurement.
    pub report: FitReport,
}

/// What to measure.
#[derive(Debug, Clone)]
pub struct FitJob {
    /// Checkpoints (weights files or training directories).
    pub checkpoints: Vec<PathBuf>,
    /// Demo file (default: each model's training demos).
    pub demos: Option<PathBuf>,
    /// Only the first N demos of `demos` (default: all; for the training set, the count
    /// the model trained on).
    pub max_demos: Option<usize>,
    /// The probe's settings.
    pub request: FitRequest,
    /// Where to write the reports.
    pub out: Option<PathBuf>,
    /// Replace an existing `out`.
    pub force: bool,
}

/// Demo files read for a probe, each once: a multi-checkpoint `fit` and `fit --sweep` ask
/// for the same files (a held-out set, a shared training set) for many models.
#[derive(Default)]
pub struct DemoCache {
    loaded: Vec<LoadedDemos>,
}

/// One demo file's first `max_demos` episodes with what the checks need.
struct LoadedDemos {
    path: PathBuf,
    max_demos: Option<usize>,
    episodes: Vec<TrainEpisode>,
    /// The task the file records, if it records one.
    task: Option<String>,
    /// SHA-256 of the file (training-set detection).
    hash: String,
}

impl DemoCache {
    /// Index of `demos` in the cache, reading the file on first use.
    fn load(&mut self, demos: &TrainDemos) -> Result<usize, HarnessError> {
        if let Some(i) = self
            .loaded
            .iter()
            .position(|l| l.path == demos.path && l.max_demos == demos.max_demos)
        {
            return Ok(i);
        }
        if !demos.path.is_file() {
            return Err(HarnessError::Invalid {
                what: "--demos".into(),
                value: demos.path.display().to_string(),
                accepted: "an existing demo file".into(),
            });
        }
        let (episodes, ds, _) = load_episodes(&demos.path, demos.max_demos)?;
        self.loaded.push(LoadedDemos {
            path: demos.path.clone(),
            max_demos: demos.max_demos,
            episodes,
            task: dataset_task(&ds),
            hash: dataset_hash(&demos.path)?,
        });
        Ok(self.loaded.len() - 1)
    }

    /// The task recorded by the whole file at `path` (read into the cache).
    pub fn task_of(&mut self, path: &Path) -> Result<Option<String>, HarnessError> {
        let i = self.load(&TrainDemos {
            path: path.to_path_buf(),
            max_demos: None,
        })?;
        Ok(self.loaded[i].task.clone())
    }
}

/// A checkpoint ready to measure: everything checked, nothing computed.
struct Planned {
    ckpt: Checkpoint,
    fit: segbench_policies::api::FitFn,
    /// Index of its demos in the [`DemoCache`].
    demos: usize,
    training_set: bool,
}

fn plan_one(path: &Path, job: &FitJob, cache: &mut DemoCache) -> Result<Planned, HarnessError> {
    let ckpt = Checkpoint::open(path)?;
    let entry = registry::lookup(&ckpt.meta.policy).map_err(|e| policy_err("checkpoint", e))?;
    let Some(fit) = entry.fit else {
        let with: Vec<&str> = registry::entries()
            .iter()
            .filter(|e| e.fit.is_some())
            .map(|e| e.name)
            .collect();
        return Err(HarnessError::Invalid {
            what: format!("checkpoint {}", ckpt.weights.display()),
            value: format!("policy `{}`", ckpt.meta.policy),
            accepted: format!(
                "a checkpoint of a policy with a fit probe: {}",
                with.join(", ")
            ),
        });
    };
    let demos = match &job.demos {
        Some(p) => TrainDemos {
            path: p.clone(),
            max_demos: job.max_demos,
        },
        None => {
            let mut d = ckpt.training_demos().ok_or_else(|| HarnessError::Invalid {
                what: format!("training demos of {}", ckpt.weights.display()),
                value: "no train_info.json naming a readable file beside the weights".into(),
                accepted: "a training directory with its train_info.json, or `--demos FILE`".into(),
            })?;
            if job.max_demos.is_some() {
                d.max_demos = job.max_demos;
            }
            d
        }
    };
    let i = cache.load(&demos)?;
    let loaded = &cache.loaded[i];
    if let Some(t) = loaded.task.as_deref() {
        if t != ckpt.meta.task {
            return Err(HarnessError::Invalid {
                what: "--demos".into(),
                value: format!("{} (demos of task `{t}`)", demos.path.display()),
                accepted: format!("demos of the checkpoint's task `{}`", ckpt.meta.task),
            });
        }
    }
    let training_set = loaded.hash == ckpt.meta.dataset_hash;
    Ok(Planned {
        ckpt,
        fit,
        demos: i,
        training_set,
    })
}

/// Runs the probe on every checkpoint (all checked first) and returns the reports.
pub fn fit(job: &FitJob) -> Result<Vec<FitInfo>, HarnessError> {
    fit_cached(job, &mut DemoCache::default())
}

/// [`fit`] with demo files read through `cache` (shared across calls by `fit --sweep`).
pub fn fit_cached(job: &FitJob, cache: &mut DemoCache) -> Result<Vec<FitInfo>, HarnessError> {
    if job.checkpoints.is_empty() {
        return Err(HarnessError::Invalid {
            what: "checkpoints".into(),
            value: "none".into(),
            accepted: "one or more weights files or training directories".into(),
        });
    }
    if job.request.batch_size == 0 {
        return Err(HarnessError::Invalid {
            what: "--batch-size".into(),
            value: "0".into(),
            accepted: "1 or more".into(),
        });
    }
    if let Some(0) = job.request.sampling_steps {
        return Err(HarnessError::Invalid {
            what: "--sampling-steps".into(),
            value: "0".into(),
            accepted: "1 ..= the model's training diffusion steps K".into(),
        });
    }
    let planned: Vec<Planned> = job
        .checkpoints
        .iter()
        .map(|p| plan_one(p, job, cache))
        .collect::<Result<_, _>>()?;
    if let Some(out) = &job.out {
        let inputs: Vec<(&str, &Path)> = planned
            .iter()
            .flat_map(|p| {
                [
                    ("checkpoint", p.ckpt.weights.as_path()),
                    ("--demos", cache.loaded[p.demos].path.as_path()),
                ]
            })
            .collect();
        check_new_output(out, "--out", &inputs, job.force)?;
    }
    let device = candle_core::Device::Cpu;
    let mut infos = Vec::with_capacity(planned.len());
    for p in &planned {
        let demos = &cache.loaded[p.demos];
        let report = (p.fit)(&p.ckpt.weights, &device, &demos.episodes, &job.request)
            .map_err(|e| policy_err("fit", e))?;
        infos.push(FitInfo {
            checkpoint: p.ckpt.weights.display().to_string(),
            task: p.ckpt.meta.task.clone(),
            demos: demos.path.display().to_string(),
            num_demos: demos.episodes.len(),
            training_set: p.training_set,
            report,
        });
    }
    if let Some(out) = &job.out {
        write_result(out, &infos)?;
    }
    Ok(infos)
}

/// The Markdown table of `infos`: one row per checkpoint, mean / p95 of each metric.
pub fn table(infos: &[FitInfo]) -> String {
    let mut names: Vec<String> = Vec::new();
    for i in infos {
        for m in &i.report.metrics {
            if !names.contains(&m.name) {
                names.push(m.name.clone());
            }
        }
    }
    let mut s = format!(
        "| checkpoint | task | demos | samples | SS | {} |\n|---|---|---|---:|---:|{}\n",
        names
            .iter()
            .map(|n| format!("{n} mean / p95"))
            .collect::<Vec<_>>()
            .join(" | "),
        "---:|".repeat(names.len())
    );
    for i in infos {
        let cells: Vec<String> = names
            .iter()
            .map(|n| match i.report.metric(n) {
                Some(m) => format!("{} / {}", short(m.mean), short(m.p95)),
                None => "-".into(),
            })
            .collect();
        s.push_str(&format!(
            "| {} | {} | {}{} | {} | {} | {} |\n",
            i.checkpoint,
            i.task,
            i.num_demos,
            if i.training_set { " (training)" } else { "" },
            i.report.samples,
            i.report.sampling_steps,
            cells.join(" | ")
        ));
    }
    s
}

/// A number in a table cell: 0 decimals from 100, 2 from 1, else 4.
pub(crate) fn short(v: f64) -> String {
    if v.abs() >= 100.0 {
        format!("{v:.0}")
    } else if v.abs() >= 1.0 {
        format!("{v:.2}")
    } else {
        format!("{v:.4}")
    }
}

/// `segbench fit CHECKPOINT...`: measures, prints the table, writes `--out`.
pub fn run(job: FitJob) -> Result<(), HarnessError> {
    let infos = fit(&job)?;
    print!("{}", table(&infos));
    if let Some(out) = &job.out {
        println!("wrote {}", out.display());
    }
    Ok(())
}
