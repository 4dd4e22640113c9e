//! The trained DP model: its checkpoint metadata, training on sliding-window samples with
//! the shared DDPM objective ([`CondModel`]), checkpoint save / load, and its
//! [`RegisteredModel`] implementation (the registry's train / load entries).

use candle_core::Device;
use serde::{Deserialize, Serialize};

use segbench_core::traj::{extract_waypoints_for_demo, relabel_to_waypoints, AweConfig};
use segbench_core::ObsLayout;

use crate::api::{ModelCard, RegisteredModel, TrainData, Trained};
use crate::common::error::{EngineError, Result};
use crate::common::params::ParamStore;
use crate::cond_model::{CondModel, CondModelSpec, TrainProgress};
use crate::dp::config::{DpConfig, DpInference};
use crate::dp::policy::DpPolicy;
use crate::dp::samples::build_dp_samples;
use crate::samples::{EefFields, TrainEpisode};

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
    data: &TrainData,
    cfg: &DpConfig,
    progress: &mut dyn FnMut(TrainProgress),
) -> Result<DpModel> {
    let (episodes, device) = (data.episodes, data.device);
    cfg.validate()?;
    let relabelled;
    let episodes = match &cfg.awe {
        Some(awe) => {
            relabelled = relabel_with_awe(episodes, data.obs_layout, awe)?;
            &relabelled[..]
        }
        None => episodes,
    };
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
        data.obs_layout,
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
        task: data.task.to_string(),
        config: cfg.clone(),
        model: model.spec.clone(),
        obs_layout: data.obs_layout.clone(),
        dataset_hash: data.dataset_hash.to_string(),
        train_samples: samples.n,
        train_steps: steps,
        final_loss: last_loss,
    };
    Ok(DpModel { meta, model })
}

impl DpModel {}

/// DP+AWE's training targets: each demo's actions relabelled with the absolute action of the
/// next AWE waypoint after each step (waypoints of the observed end-effector path, shifted
/// by one as the authors do; the last frame keeps its own action).
pub fn relabel_with_awe(
    episodes: &[TrainEpisode],
    obs_layout: &ObsLayout,
    awe: &AweConfig,
) -> Result<Vec<TrainEpisode>> {
    let eef = EefFields::from_layout(obs_layout)
        .map_err(|e| EngineError::invalid("DP+AWE observations", e, "end-effector fields"))?;
    episodes
        .iter()
        .enumerate()
        .map(|(i, ep)| {
            let (pos, quat) = eef.poses(ep).map_err(|e| {
                EngineError::invalid(format!("demo {i}"), e, "an episode usable by AWE")
            })?;
            let w = extract_waypoints_for_demo(i, &ep.actions, &pos, &quat, awe)?;
            Ok(TrainEpisode {
                obs: ep.obs.clone(),
                actions: relabel_to_waypoints(&ep.actions, &w)?,
            })
        })
        .collect()
}

impl RegisteredModel for DpModel {
    const NAME: &'static str = POLICY_NAME;
    type Meta = DpMeta;
    type Config = DpConfig;
    type Runtime = DpPolicy;

    fn train(
        data: &TrainData,
        cfg: &DpConfig,
        progress: &mut dyn FnMut(TrainProgress),
    ) -> Result<Trained<Self>> {
        train_dp(data, cfg, progress).map(Trained::from)
    }

    fn from_meta(meta: DpMeta, device: &Device) -> Result<Self> {
        meta.config.validate()?;
        let model = CondModel::build(meta.model.clone(), device)?;
        Ok(DpModel { meta, model })
    }

    fn checkpoint_parts(&self) -> (&DpMeta, &ParamStore) {
        (&self.meta, &self.model.params)
    }

    fn card(&self) -> ModelCard {
        ModelCard {
            train_samples: self.meta.train_samples,
            params: self.model.params.num_elements(),
            summary: serde_json::json!({
                "policy": POLICY_NAME,
                "train_samples": self.meta.train_samples,
                "train_steps": self.meta.train_steps,
                "final_loss": self.meta.final_loss,
                "params": self.model.params.num_elements(),
            }),
        }
    }

    fn config(&self) -> &DpConfig {
        &self.meta.config
    }

    fn into_runtime(self, inference: DpInference) -> Result<DpPolicy> {
        DpPolicy::new(self, inference)
    }
}
