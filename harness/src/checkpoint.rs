//! A trained checkpoint as the harness sees it: the weights path and its sidecar, read once.
//!
//! [`Checkpoint::open`] takes a weights file or a training directory, reads `model.json`
//! once and keeps the fields every policy writes there, typed ([`CheckpointMeta`]: policy
//! name, task, observation layout, dataset hash, resolved config, training statistics and,
//! for SegDiff, the reconstruction statistics). [`Checkpoint::load`] hands the weights to
//! the registry entry named by that policy, so nothing in the harness looks fields up by
//! name in a sidecar.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use segbench_core::{ObsLayout, Policy};
use segbench_data::dataset_hash;
use segbench_policies::api::LoadData;
use segbench_policies::common::checkpoint::{read_checkpoint_meta, CheckpointSidecar};
use segbench_policies::common::error::EngineError;
use segbench_policies::registry;
use segbench_policies::samples::TrainEpisode;
use segbench_policies::segdiff::ReconStats;

use crate::cmd::train::load_episodes;
use crate::error::{policy_err, HarnessError};
use crate::results::{read_result, weights_path, TrainInfo, TRAIN_INFO};

/// The sidecar metadata every policy writes (policy-specific fields are not kept here).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct CheckpointMeta {
    /// Policy registry name.
    pub policy: String,
    /// Task id the demos came from.
    pub task: String,
    /// The resolved training config.
    pub config: serde_json::Value,
    /// Observation layout of the task.
    pub obs_layout: ObsLayout,
    /// SHA-256 of the demo file.
    pub dataset_hash: String,
    /// Training samples used.
    pub train_samples: usize,
    /// Mean loss over the last reporting window.
    pub final_loss: f32,
    /// DDIM reconstruction statistics (SegDiff only).
    #[serde(default)]
    pub recon: Option<ReconStats>,
}

/// Where a model's training demonstrations are: a dataset file and how many of its demos
/// (the first N; `None` = all) the training took.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainDemos {
    /// The dataset file.
    pub path: PathBuf,
    /// Demos taken from its start (`None`: all).
    pub max_demos: Option<usize>,
}

/// An opened checkpoint.
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint {
    /// The weights file (`model.safetensors`).
    pub weights: PathBuf,
    /// Hex SHA-256 of the weights file, as the sidecar records it.
    pub weights_sha256: String,
    /// The sidecar's metadata.
    pub meta: CheckpointMeta,
}

/// A checkpoint argument as a weights path: a `.safetensors` file, or a directory holding
/// `model.safetensors`.
pub fn resolve_checkpoint(p: &Path) -> PathBuf {
    if p.is_dir() {
        weights_path(p)
    } else {
        p.to_path_buf()
    }
}

impl Checkpoint {
    /// Opens the checkpoint at `path` (weights file or training directory), reading its
    /// sidecar once.
    pub fn open(path: &Path) -> Result<Self, HarnessError> {
        let weights = resolve_checkpoint(path);
        let side: CheckpointSidecar<CheckpointMeta> =
            read_checkpoint_meta(&weights).map_err(|e| policy_err("checkpoint", e))?;
        Ok(Checkpoint {
            weights,
            weights_sha256: side.weights_sha256,
            meta: side.meta,
        })
    }

    /// Loads the policy with inference overrides, through its registry entry. `demos` are
    /// the model's training demonstrations, read only if the policy needs them for these
    /// overrides (SegDiff's delta at another IS / SS) and refused unless the file is the one
    /// the model was trained on (its SHA-256 against the sidecar's `dataset_hash`).
    pub fn load(
        &self,
        overrides: &[(String, String)],
        device: &candle_core::Device,
        demos: Option<&TrainDemos>,
    ) -> Result<Box<dyn Policy>, HarnessError> {
        let entry = registry::lookup(&self.meta.policy).map_err(|e| policy_err("checkpoint", e))?;
        let expected = self.meta.dataset_hash.clone();
        let reader =
            |d: &TrainDemos| -> segbench_policies::common::error::Result<Vec<TrainEpisode>> {
                let engine = |e: HarnessError| {
                    EngineError::invalid("training demos", e, "a readable dataset")
                };
                let hash = dataset_hash(&d.path).map_err(|e| engine(e.into()))?;
                if hash != expected {
                    return Err(EngineError::invalid(
                        "training demos",
                        format!(
                            "{} (SHA-256 {})",
                            d.path.display(),
                            &hash[..hash.len().min(16)]
                        ),
                        format!(
                            "the file the model was trained on (SHA-256 {})",
                            &expected[..expected.len().min(16)]
                        ),
                    ));
                }
                let (episodes, _, _) = load_episodes(&d.path, d.max_demos).map_err(engine)?;
                Ok(episodes)
            };
        let read = demos.map(|d| move || reader(d));
        let data = LoadData {
            demos: read.as_ref().map(|f| {
                f as &dyn Fn() -> segbench_policies::common::error::Result<Vec<TrainEpisode>>
            }),
        };
        (entry.load)(&self.weights, overrides, device, &data)
            .map_err(|e| policy_err("checkpoint", e))
    }

    /// How many demos the model trained on, from `train_info.json` beside the weights.
    pub fn trained_demo_count(&self) -> Option<usize> {
        let info: TrainInfo = read_result(&self.weights.parent()?.join(TRAIN_INFO)).ok()?;
        Some(info.num_demos)
    }

    /// The training demos `train_info.json` beside the weights names (`demos`, first
    /// `num_demos` of them), if that file exists and names one that exists.
    pub fn training_demos(&self) -> Option<TrainDemos> {
        let dir = self.weights.parent()?;
        let info: TrainInfo = read_result(&dir.join(TRAIN_INFO)).ok()?;
        let path = PathBuf::from(&info.demos);
        path.is_file().then_some(TrainDemos {
            path,
            max_demos: Some(info.num_demos),
        })
    }
}
