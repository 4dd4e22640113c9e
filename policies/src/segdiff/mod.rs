//! SegDiff: Segmented Trajectory Modeling (training on `t -> next keypose` segments
//! resampled to length L) and Dynamic Temporal Ensembling (DDIM-inversion-validated action
//! buffers at inference).

pub mod config;
pub mod dte;
pub mod model;
pub mod policy;
pub mod samples;

pub use config::{DeltaSpec, ReconConfig, ReconStats, SegDiffConfig, SegDiffInference};
pub use dte::{Branch, DteMode};
pub use model::{train_segdiff, SegDiffMeta, SegDiffModel, POLICY_NAME};
pub use policy::SegDiffPolicy;
pub use samples::{build_segdiff_samples, SampleSet, TrainEpisode};

use std::path::Path;

use candle_core::Device;
use segbench_core::Policy;

use crate::common::error::Result;
use crate::cond_model::TrainProgress;
use crate::registry::{
    config_json, resolve_json, resolve_profile, with_overrides, InferenceOverrides, PolicyEntry,
    RegistryConfig, TrainOutput, TrainRequest,
};

/// The registry line of SegDiff.
pub const fn registry_entry() -> PolicyEntry {
    PolicyEntry {
        name: POLICY_NAME,
        about: "SegDiff: segmented trajectory diffusion with dynamic temporal ensembling",
        train: train_entry,
        load: load_entry,
        resolve: resolve_json::<SegDiffConfig>,
    }
}

fn train_entry(req: &TrainRequest, progress: &mut dyn FnMut(TrainProgress)) -> Result<TrainOutput> {
    let cfg: SegDiffConfig = resolve_profile(req.profile, req.config_toml, req.sets, req.seed)?;
    let (model, recon) = train_segdiff(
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
        "final_loss": model.meta.final_loss,
        "recon": model.meta.recon,
    });
    Ok(TrainOutput {
        weights: req.out.to_path_buf(),
        resolved_config: config_json(&cfg)?,
        summary,
        recon: recon.sample.into_iter().zip(recon.rmse).collect(),
    })
}

fn load_entry(
    weights: &Path,
    overrides: &[(String, String)],
    device: &Device,
) -> Result<Box<dyn Policy>> {
    let model = SegDiffModel::load(weights, device)?;
    let inf = with_overrides(&model.meta.config.inference, overrides)?;
    Ok(Box::new(SegDiffPolicy::new(model, inf)?))
}

impl RegistryConfig for SegDiffConfig {
    fn named_profile(name: &str) -> Result<Self> {
        SegDiffConfig::profile(name)
    }
    fn set_seed(&mut self, seed: u64) {
        self.train.seed = seed;
    }
    fn check(&self) -> Result<()> {
        SegDiffConfig::validate(self)
    }
}

impl InferenceOverrides for SegDiffInference {
    fn override_key(&mut self, key: &str, value: &str) -> Result<()> {
        SegDiffInference::set(self, key, value)
    }
}
