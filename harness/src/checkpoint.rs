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
use segbench_policies::common::checkpoint::{read_checkpoint_meta, CheckpointSidecar};
use segbench_policies::registry;
use segbench_policies::segdiff::ReconStats;

use crate::error::{policy_err, HarnessError};
use crate::results::weights_path;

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

    /// Loads the policy with inference overrides, through its registry entry.
    pub fn load(
        &self,
        overrides: &[(String, String)],
        device: &candle_core::Device,
    ) -> Result<Box<dyn Policy>, HarnessError> {
        let entry = registry::lookup(&self.meta.policy).map_err(|e| policy_err("checkpoint", e))?;
        (entry.load)(&self.weights, overrides, device).map_err(|e| policy_err("checkpoint", e))
    }
}
