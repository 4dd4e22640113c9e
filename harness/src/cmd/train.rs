//! `segbench train`: demos (robomimic HDF5) -> a trained policy checkpoint.
//!
//! Writes `<out>/model.safetensors`, its JSON sidecar, and `<out>/train_info.json` (a
//! [`TrainInfo`]: the fully resolved config and a summary); `--dump-recon` adds the
//! per-sample DDIM reconstruction RMSE as CSV (the paper's threshold statistics). The demo
//! file may be segbench's own or a real robomimic low-dim dataset (7-d OSC_POSE actions),
//! told apart by the action width and converted on load by [`segbench_data::robomimic`].
//! The checkpoint directory is staged and published whole ([`crate::publish`]): a kill at
//! any point leaves `--out` as it was or holding the new checkpoint complete, and an `--out`
//! holding anything but a checkpoint is refused before any compute.
//! [`train`] is the library call (sweeps run it); [`run`] is the subcommand around it.

use std::path::{Path, PathBuf};

use segbench_data::robomimic::{self, DatasetFormat, ImportReport};
use segbench_data::{dataset_hash, Dataset};
use segbench_policies::api::{TrainData, TrainRequest};
use segbench_policies::cond_model::TrainProgress;
use segbench_policies::registry;
use segbench_policies::samples::TrainEpisode;

use crate::atomic::{check_new_output, write_atomic};
use crate::error::{policy_err, HarnessError};
use crate::progress;
use crate::publish::{check_checkpoint_dir, Staging};
use crate::results::{weights_path, write_result, LossPoint, TrainInfo, TRAIN_INFO};

/// What to train.
#[derive(Debug, Clone)]
pub struct TrainJob {
    /// Policy registry name.
    pub policy: String,
    /// Expected task id (checked against the dataset's env_args when both are known).
    pub task: Option<String>,
    /// Demo file.
    pub demos: PathBuf,
    /// Use only the first N demos (None = all).
    pub max_demos: Option<usize>,
    /// Profile name (`quick` / `paper`).
    pub profile: String,
    /// Optional TOML config file.
    pub config: Option<PathBuf>,
    /// Dotted overrides.
    pub sets: Vec<(String, String)>,
    /// Training seed.
    pub seed: u64,
    /// Output directory.
    pub out: PathBuf,
    /// Write per-sample reconstruction RMSE here (CSV).
    pub dump_recon: Option<PathBuf>,
}

/// Reads demos (either format) as the policies see them, returning them with the dataset
/// and, for a converted robomimic file, the import report.
pub fn load_episodes(
    path: &Path,
    max_demos: Option<usize>,
) -> Result<(Vec<TrainEpisode>, Dataset, Option<ImportReport>), HarnessError> {
    let (ds, import) = robomimic::open_any(path)?;
    let n = max_demos.unwrap_or(ds.demos.len());
    if n > ds.demos.len() {
        return Err(HarnessError::Invalid {
            what: format!("demo count for {}", path.display()),
            value: n.to_string(),
            accepted: format!("at most the {} demos the file holds", ds.demos.len()),
        });
    }
    let episodes = ds.demos[..n]
        .iter()
        .map(|d| TrainEpisode {
            obs: d.obs.iter().map(|o| o.state.clone()).collect(),
            actions: d.actions.clone(),
        })
        .collect();
    Ok((episodes, ds, import))
}

/// The segbench task id recorded in a dataset: `env_args.segbench_id` (written by the Python
/// bridge and the robomimic importer, whose `env_name` is robosuite's, e.g. `Lift`), else
/// `env_args.env_name` (native tasks write their id there).
pub fn dataset_task(ds: &Dataset) -> Option<String> {
    ["segbench_id", "env_name"]
        .iter()
        .find_map(|k| ds.env_args.get(*k).and_then(|v| v.as_str()))
        .map(str::to_string)
}

/// Runs a training job; `progress` sees every report.
pub fn train(
    job: &TrainJob,
    progress: &mut dyn FnMut(TrainProgress),
) -> Result<TrainInfo, HarnessError> {
    let entry = registry::lookup(&job.policy).map_err(|e| policy_err(&job.policy, e))?;
    check_checkpoint_dir(&job.out)?;
    if let Some(csv) = &job.dump_recon {
        // Replacing an earlier CSV is what sweeps do; replacing the demos never is.
        check_new_output(csv, "--dump-recon", &[("--demos", &job.demos)], true)?;
    }
    let (episodes, ds, import) = load_episodes(&job.demos, job.max_demos)?;
    let task = match (dataset_task(&ds), &job.task) {
        (Some(d), Some(t)) if !d.starts_with(t.as_str()) => {
            return Err(HarnessError::Invalid {
                what: "task".into(),
                value: t.clone(),
                accepted: format!("the dataset's task `{d}`"),
            })
        }
        (Some(d), _) => d,
        (None, Some(t)) => t.clone(),
        (None, None) => "unknown".to_string(),
    };
    let hash = dataset_hash(&job.demos)?;
    let config_text = match &job.config {
        Some(p) => Some(
            std::fs::read_to_string(p).map_err(|source| HarnessError::Io {
                path: p.display().to_string(),
                source,
            })?,
        ),
        None => None,
    };
    // The policy's required observation fields, against the dataset's layout, before the
    // output directory exists or any step runs.
    (entry.check_layout)(
        &job.profile,
        config_text.as_deref(),
        &job.sets,
        job.seed,
        &ds.layout,
    )
    .map_err(|e| policy_err(&job.policy, e))?;
    // Everything is written into a staging directory and published over `--out` whole at
    // the end (crate::publish), so a kill leaves the previous checkpoint intact.
    let staging = Staging::create(&job.out)?;
    let weights = weights_path(staging.path());
    let device = candle_core::Device::Cpu;
    let req = TrainRequest {
        data: TrainData {
            episodes: &episodes,
            task: &task,
            obs_layout: &ds.layout,
            dataset_hash: &hash,
            device: &device,
        },
        profile: &job.profile,
        config_toml: config_text.as_deref(),
        sets: &job.sets,
        seed: job.seed,
        out: &weights,
    };
    let t0 = std::time::Instant::now();
    let mut loss_curve = Vec::new();
    let out = (entry.train)(&req, &mut |p: TrainProgress| {
        if p.mean_loss.is_finite() {
            loss_curve.push(LossPoint {
                step: p.step,
                loss: p.mean_loss,
            });
        }
        progress(p)
    })
    .map_err(|e| policy_err(&job.policy, e))?;
    let info = TrainInfo {
        policy: job.policy.clone(),
        task,
        demos: job.demos.display().to_string(),
        dataset_format: if import.is_some() {
            DatasetFormat::Robomimic
        } else {
            DatasetFormat::Segbench
        },
        import,
        num_demos: episodes.len(),
        dataset_sha256: hash,
        seed: job.seed,
        profile: job.profile.clone(),
        config: out.resolved_config,
        summary: out.summary,
        train_s: t0.elapsed().as_secs_f64(),
        // Where the weights are once published (the policy wrote them into the staging
        // directory under the same file name).
        weights: job
            .out
            .join(out.weights.file_name().unwrap_or_default())
            .display()
            .to_string(),
        loss_curve,
    };
    write_result(&staging.path().join(TRAIN_INFO), &info)?;
    // A reconstruction CSV inside `--out` (a sweep's `recon.csv`) is part of the published
    // directory; one elsewhere is written after it.
    let recon_csv = job.dump_recon.as_ref().map(|path| {
        let csv = out
            .recon
            .iter()
            .fold(String::from("sample,rmse\n"), |mut s, (i, r)| {
                s.push_str(&format!("{i},{r}\n"));
                s
            });
        let inside = path.parent() == Some(job.out.as_path());
        (path, csv, inside)
    });
    if let Some((path, csv, true)) = &recon_csv {
        let name = path.file_name().unwrap_or_default();
        write_atomic(&staging.path().join(name), csv.as_bytes())?;
    }
    staging.publish()?;
    if let Some((path, csv, false)) = &recon_csv {
        write_atomic(path, csv.as_bytes())?;
    }
    Ok(info)
}

/// `segbench train ...`: trains with a progress bar, prints the summary and the weights path.
pub fn run(job: &TrainJob) -> Result<(), HarnessError> {
    let bar = progress::bar(1, &format!("train {}", job.policy));
    let info = train(job, &mut |p| {
        bar.set_length(p.total);
        bar.set_position(p.step);
        bar.set_message(format!("train {} loss {:.4}", job.policy, p.mean_loss));
    })?;
    bar.finish_and_clear();
    let summary =
        serde_json::to_string_pretty(&info.summary).map_err(|e| HarnessError::Format {
            path: TRAIN_INFO.into(),
            message: e.to_string(),
        })?;
    println!("{summary}");
    println!("wrote {}", weights_path(&job.out).display());
    Ok(())
}
