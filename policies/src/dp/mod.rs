//! Diffusion Policy (Chi et al.), the paper's DP baseline: a conditional diffusion model
//! over sliding windows of `horizon` actions, executed receding-horizon either without
//! temporal ensembling (`n_action_steps` per prediction, DP w/o TE) or re-planning every
//! step with vanilla temporal ensembling (DP w/ TE).
//!
//! Training reuses [`CondModel`] (the DDPM objective of the shared engine) on the samples
//! of [`samples::build_dp_samples`]; the checkpoint is a safetensors file plus a JSON
//! sidecar with `policy = "dp"`, the resolved config, the network spec and normalizers,
//! the observation layout, the task and the dataset hash.

pub mod chunk_exec;
pub mod config;
pub mod ensemble;
pub mod policy;
pub mod samples;

pub use chunk_exec::ChunkExecutor;
pub use config::{DpConfig, DpInference};
pub use ensemble::{EnsembleWeights, TemporalEnsembler};
pub use policy::DpPolicy;
pub use samples::build_dp_samples;

use std::path::Path;

use candle_core::Device;
use serde::{Deserialize, Serialize};

use segbench_core::{ObsLayout, Policy};

use crate::common::checkpoint::{
    load_checkpoint, read_checkpoint_meta, save_checkpoint, CheckpointSidecar,
};
use crate::common::error::{EngineError, Result};
use crate::cond_model::{CondModel, CondModelSpec, TrainProgress};
use crate::registry::{
    config_json, resolve_json, resolve_profile, with_overrides, InferenceOverrides, PolicyEntry,
    RegistryConfig, TrainOutput, TrainRequest,
};
use crate::segdiff::samples::TrainEpisode;

/// Registry name of the policy (also the checkpoint's `policy` field).
pub const POLICY_NAME: &str = "dp";

/// What a DP checkpoint's sidecar carries besides the engine's fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DpMeta {
    /// Always [`POLICY_NAME`].
    pub policy: String,
    /// Task id the demos came from.
    pub task: String,
    /// Resolved configuration.
    pub config: DpConfig,
    /// Network / normalizer spec.
    pub model: CondModelSpec,
    /// Observation layout of the task.
    pub obs_layout: ObsLayout,
    /// SHA-256 of the demo file.
    pub dataset_hash: String,
    /// Training samples used.
    pub train_samples: usize,
    /// Optimisation steps run.
    pub train_steps: u64,
    /// Mean loss over the last reporting window.
    pub final_loss: f32,
}

/// A trained DP model.
#[derive(Debug)]
pub struct DpModel {
    /// Sidecar metadata.
    pub meta: DpMeta,
    /// The diffusion model.
    pub model: CondModel,
}

/// Trains DP on `episodes`.
pub fn train_dp(
    episodes: &[TrainEpisode],
    cfg: &DpConfig,
    task: &str,
    obs_layout: &ObsLayout,
    dataset_hash: &str,
    device: &Device,
    progress: &mut dyn FnMut(TrainProgress),
) -> Result<DpModel> {
    cfg.validate()?;
    let samples = build_dp_samples(episodes, cfg.n_obs_steps, cfg.horizon)
        .map_err(|e| EngineError::invalid("demonstrations", e, "episodes usable for DP"))?;
    let steps = cfg.total_steps(samples.n);
    let mut last_loss = f32::NAN;
    let model = CondModel::train(
        &samples,
        &cfg.net,
        &cfg.diffusion,
        &cfg.train,
        &cfg.normalizer,
        cfg.batch_size,
        steps,
        device,
        &mut |p| {
            last_loss = p.mean_loss;
            progress(p)
        },
    )?;
    let meta = DpMeta {
        policy: POLICY_NAME.to_string(),
        task: task.to_string(),
        config: cfg.clone(),
        model: model.spec.clone(),
        obs_layout: obs_layout.clone(),
        dataset_hash: dataset_hash.to_string(),
        train_samples: samples.n,
        train_steps: steps,
        final_loss: last_loss,
    };
    Ok(DpModel { meta, model })
}

impl DpModel {
    /// Saves weights and sidecar atomically at `weights` (`.safetensors`; sidecar `.json`).
    pub fn save(&self, weights: &Path) -> Result<()> {
        save_checkpoint(weights, &self.model.params, &self.meta)
    }

    /// Loads a DP checkpoint; a checkpoint of another policy is an error naming it.
    pub fn load(weights: &Path, device: &Device) -> Result<Self> {
        let side: CheckpointSidecar<serde_json::Value> = read_checkpoint_meta(weights)?;
        check_policy_field(weights, &side.meta, POLICY_NAME)?;
        let meta: DpMeta =
            serde_json::from_value(side.meta).map_err(|e| EngineError::Checkpoint {
                path: weights.to_path_buf(),
                message: format!("sidecar metadata does not match this version's DP config: {e}"),
            })?;
        meta.config.validate()?;
        let model = CondModel::build(meta.model.clone(), device)?;
        load_checkpoint(weights, &model.params)?;
        Ok(DpModel { meta, model })
    }
}

/// Errors unless the sidecar metadata's `policy` field is `expected`.
pub(crate) fn check_policy_field(
    weights: &Path,
    meta: &serde_json::Value,
    expected: &str,
) -> Result<()> {
    let policy = meta
        .get("policy")
        .and_then(|p| p.as_str())
        .unwrap_or("<none>");
    if policy != expected {
        return Err(EngineError::Checkpoint {
            path: weights.to_path_buf(),
            message: format!("checkpoint is for policy `{policy}`, not `{expected}`"),
        });
    }
    Ok(())
}

/// The registry line of DP.
pub const fn registry_entry() -> PolicyEntry {
    PolicyEntry {
        name: POLICY_NAME,
        about: "Diffusion Policy: sliding-window action diffusion, with or without vanilla temporal ensembling",
        train: train_entry,
        load: load_entry,
        resolve: resolve_json::<DpConfig>,
    }
}

fn train_entry(req: &TrainRequest, progress: &mut dyn FnMut(TrainProgress)) -> Result<TrainOutput> {
    let cfg: DpConfig = resolve_profile(req.profile, req.config_toml, req.sets, req.seed)?;
    let model = train_dp(
        req.episodes,
        &cfg,
        req.task,
        req.obs_layout,
        req.dataset_hash,
        req.device,
        progress,
    )?;
    model.save(req.out)?;
    let summary = serde_json::json!({
        "policy": POLICY_NAME,
        "train_samples": model.meta.train_samples,
        "train_steps": model.meta.train_steps,
        "final_loss": model.meta.final_loss,
        "params": model.model.params.num_elements(),
    });
    Ok(TrainOutput {
        weights: req.out.to_path_buf(),
        resolved_config: config_json(&cfg)?,
        summary,
        recon: Vec::new(),
    })
}

fn load_entry(
    weights: &Path,
    overrides: &[(String, String)],
    device: &Device,
) -> Result<Box<dyn Policy>> {
    let model = DpModel::load(weights, device)?;
    let inf = with_overrides(&model.meta.config.inference, overrides)?;
    Ok(Box::new(DpPolicy::new(model, inf)?))
}

impl RegistryConfig for DpConfig {
    fn named_profile(name: &str) -> Result<Self> {
        DpConfig::profile(name)
    }
    fn set_seed(&mut self, seed: u64) {
        self.train.seed = seed;
    }
    fn check(&self) -> Result<()> {
        DpConfig::validate(self)
    }
}

impl InferenceOverrides for DpInference {
    fn override_key(&mut self, key: &str, value: &str) -> Result<()> {
        DpInference::set(self, key, value)
    }
}

/// Small synthetic demonstrations shared by the DP and ACT unit tests.
#[cfg(test)]
pub(crate) mod testutil {
    use segbench_core::{Action, ObsLayout};

    use crate::segdiff::samples::TrainEpisode;

    /// `[eef_pos, eef_quat, gripper, target]`.
    pub fn layout() -> ObsLayout {
        ObsLayout::from_sizes(&[
            ("eef_pos", 3),
            ("eef_quat", 4),
            ("gripper", 1),
            ("target", 3),
        ])
    }

    /// Three 10-step straight-line reaches followed by a gripper close.
    pub fn episodes() -> Vec<TrainEpisode> {
        (0..3)
            .map(|i| {
                let f = i as f32;
                let target = [0.1 * f - 0.1, 0.05, 0.1 + 0.05 * f];
                let (mut obs, mut actions) = (Vec::new(), Vec::new());
                let mut pos = [0.0f32, 0.0, 0.2];
                for t in 0..10 {
                    let g = if t >= 7 { 1.0 } else { 0.0 };
                    let mut o = pos.to_vec();
                    o.extend([0.0, 0.0, 0.0, 1.0, g]);
                    o.extend(target);
                    obs.push(o);
                    let s = ((t + 1) as f32 / 7.0).min(1.0);
                    pos = [0, 1, 2].map(|k| s * target[k] + (1.0 - s) * [0.0, 0.0, 0.2][k]);
                    actions.push(Action::new(pos, [0.0, 0.0, 0.0, 1.0], g));
                }
                TrainEpisode { obs, actions }
            })
            .collect()
    }
}
