//! Training a SegDiff model, measuring its reconstruction statistics, and checkpoints.
//!
//! After DDPM training on STM samples, the DTE threshold's statistics are measured as in the
//! paper's "DTE Threshold Analysis": every (strided) training trajectory is DDIM-inverted
//! with IS steps and re-sampled with SS steps under its own observation, and the RMSE to
//! the original (normalised units) gives max / p99 / p95. The checkpoint is a safetensors
//! file plus a JSON sidecar holding the resolved config, normalizers, statistics, the
//! observation layout, the task and the dataset hash.

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

use segbench_core::ObsLayout;

use std::path::Path;

use crate::api::{LoadData, ModelCard, RegisteredModel, TrainData, Trained};
use crate::common::error::{EngineError, Result};
use crate::common::params::ParamStore;
use crate::cond_model::{CondModel, CondModelSpec, TrainProgress};
use crate::samples::SampleSet;
use crate::segdiff::config::{ReconStats, SegDiffConfig, SegDiffInference};
use crate::segdiff::keypose_hold::FingerRange;
use crate::segdiff::policy::SegDiffPolicy;
use crate::segdiff::recon::{InferenceRecon, ReconSource};
use crate::segdiff::samples::build_segdiff_samples;
use crate::segdiff::speed::{demo_profile, PhaseSpeeds};

/// Registry name of the policy (also the checkpoint's `policy` field).
pub const POLICY_NAME: &str = "segdiff";

/// What a SegDiff checkpoint's sidecar carries besides the engine's fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegDiffMeta {
    /// Always [`POLICY_NAME`].
    pub policy: String,
    /// Task id the demos came from.
    pub task: String,
    /// Resolved configuration.
    pub config: SegDiffConfig,
    /// Network / normalizer spec.
    pub model: CondModelSpec,
    /// Reconstruction RMSE statistics (the delta candidates).
    pub recon: ReconStats,
    /// Observation layout of the task.
    pub obs_layout: ObsLayout,
    /// SHA-256 of the demo file.
    pub dataset_hash: String,
    /// Training samples used.
    pub train_samples: usize,
    /// Mean loss over the last reporting window.
    pub final_loss: f32,
    /// The demonstrations' commanded speed per segment phase (the L study's reference,
    /// [`crate::segdiff::speed`]); absent in checkpoints written before it existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub demo_speed: Option<PhaseSpeeds>,
    /// The demonstrations' extremes of the first robosuite finger, where the keypose hold
    /// reads the gripper ([`crate::segdiff::keypose_hold`]); absent for layouts without
    /// `robot0_gripper_qpos` and in checkpoints written before it existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub finger_range: Option<FingerRange>,
}

/// A trained SegDiff model.
#[derive(Debug)]
pub struct SegDiffModel {
    /// Sidecar metadata (config, stats, layout).
    pub meta: SegDiffMeta,
    /// The diffusion model.
    pub model: CondModel,
    /// The reconstruction statistics at the inference IS / SS, once
    /// [`RegisteredModel::prepare_inference`] resolved them ([`crate::segdiff::recon`]);
    /// `None`: the checkpoint's (training IS / SS).
    pub inference_recon: Option<InferenceRecon>,
}

impl SegDiffModel {
    /// The statistics delta is resolved from, and their origin.
    pub fn recon_in_use(&self) -> InferenceRecon {
        self.inference_recon
            .clone()
            .unwrap_or_else(|| InferenceRecon {
                stats: self.meta.recon.clone(),
                source: ReconSource::Checkpoint,
            })
    }
}

/// Per-sample reconstruction RMSE values, kept for `--dump-recon`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ReconValues {
    /// Index of the sample in the training set.
    pub sample: Vec<usize>,
    /// RMSE in normalised units.
    pub rmse: Vec<f32>,
}

/// The STM samples `cfg` trains on, built from `episodes` (training, and measuring the
/// reconstruction statistics again at load, [`crate::segdiff::recon`], build them here).
pub fn training_samples(
    cfg: &SegDiffConfig,
    episodes: &[crate::samples::TrainEpisode],
    layout: &ObsLayout,
) -> Result<SampleSet> {
    build_segdiff_samples(episodes, cfg.stm_shape(), layout)
        .map_err(|e| EngineError::invalid("demonstrations", e, "episodes usable for STM"))
}

/// Trains SegDiff on `episodes`.
pub fn train_segdiff(
    data: &TrainData,
    cfg: &SegDiffConfig,
    progress: &mut dyn FnMut(TrainProgress),
) -> Result<(SegDiffModel, ReconValues)> {
    let device = data.device;
    cfg.validate()?;
    let samples = training_samples(cfg, data.episodes, data.obs_layout)?;
    let demo_speed = demo_profile(data.episodes, data.obs_layout, &cfg.keypose)
        .map_err(|e| EngineError::invalid("demonstrations", e, "episodes usable for STM"))?;
    let mut last_loss = f32::NAN;
    let model = CondModel::train(
        &samples,
        &cfg.net,
        &cfg.diffusion,
        &cfg.train,
        &cfg.normalizer,
        data.obs_layout,
        cfg.batch_size,
        cfg.train_steps,
        device,
        &mut |p| {
            last_loss = p.mean_loss;
            progress(p)
        },
    )?;
    let values = reconstruction_rmse(
        &model,
        &samples,
        cfg.recon.max_samples,
        cfg.recon.batch_size,
        cfg.inference.inversion_steps,
        cfg.inference.sampling_steps,
    )?;
    let recon = ReconStats::from_values(
        &values.rmse,
        cfg.inference.inversion_steps,
        cfg.inference.sampling_steps,
    );
    let meta = SegDiffMeta {
        policy: POLICY_NAME.to_string(),
        task: data.task.to_string(),
        config: cfg.clone(),
        model: model.spec.clone(),
        recon,
        obs_layout: data.obs_layout.clone(),
        dataset_hash: data.dataset_hash.to_string(),
        train_samples: samples.n,
        final_loss: last_loss,
        demo_speed,
        finger_range: FingerRange::of_demos(data.episodes, data.obs_layout),
    };
    Ok((
        SegDiffModel {
            meta,
            model,
            inference_recon: None,
        },
        values,
    ))
}

/// DDIM invert-then-sample RMSE of (an evenly strided subset of) the training samples.
pub fn reconstruction_rmse(
    model: &CondModel,
    samples: &SampleSet,
    max_samples: usize,
    batch_size: usize,
    inversion_steps: usize,
    sampling_steps: usize,
) -> Result<ReconValues> {
    let n = samples.n;
    let take = if max_samples == 0 {
        n
    } else {
        max_samples.min(n)
    };
    let idx: Vec<usize> = (0..take).map(|j| j * n / take).collect();
    let tdim = samples.target_dim();
    let cdim = samples.cond_dim;
    let mut out = ReconValues::default();
    for chunk in idx.chunks(batch_size.max(1)) {
        let mut x = Vec::with_capacity(chunk.len() * tdim);
        let mut c = Vec::with_capacity(chunk.len() * cdim);
        for &i in chunk {
            x.extend_from_slice(&samples.target[i * tdim..(i + 1) * tdim]);
            c.extend_from_slice(&samples.cond[i * cdim..(i + 1) * cdim]);
        }
        model.spec.act_norm.normalize_slice(&mut x)?;
        let b = chunk.len();
        let x0 = Tensor::from_vec(
            x.clone(),
            (b, samples.horizon, samples.point_dim()),
            model.device(),
        )?;
        let cond = model.cond_tensor(&c)?;
        let noise = model.invert(&x0, &cond, inversion_steps)?;
        let rec = model.sample(&noise, &cond, sampling_steps)?;
        let rec = rec.flatten_all()?.to_vec1::<f32>()?;
        for (j, &i) in chunk.iter().enumerate() {
            let a = &x[j * tdim..(j + 1) * tdim];
            let r = &rec[j * tdim..(j + 1) * tdim];
            out.sample.push(i);
            out.rmse.push(crate::segdiff::dte::rmse(a, r));
        }
    }
    Ok(out)
}

impl RegisteredModel for SegDiffModel {
    const NAME: &'static str = POLICY_NAME;
    type Meta = SegDiffMeta;
    type Config = SegDiffConfig;
    type Runtime = SegDiffPolicy;

    fn train(
        data: &TrainData,
        cfg: &SegDiffConfig,
        progress: &mut dyn FnMut(TrainProgress),
    ) -> Result<Trained<Self>> {
        let (model, recon) = train_segdiff(data, cfg, progress)?;
        Ok(Trained {
            model,
            recon: recon.sample.into_iter().zip(recon.rmse).collect(),
        })
    }

    fn from_meta(meta: SegDiffMeta, device: &Device) -> Result<Self> {
        meta.config.validate()?;
        let model = CondModel::build(meta.model.clone(), device)?;
        Ok(SegDiffModel {
            meta,
            model,
            inference_recon: None,
        })
    }

    fn checkpoint_parts(&self) -> (&SegDiffMeta, &ParamStore) {
        (&self.meta, &self.model.params)
    }

    fn card(&self) -> ModelCard {
        ModelCard {
            train_samples: self.meta.train_samples,
            params: self.model.params.num_elements(),
            summary: serde_json::json!({
                "policy": POLICY_NAME,
                "train_samples": self.meta.train_samples,
                "final_loss": self.meta.final_loss,
                "recon": self.meta.recon,
                "demo_speed": self.meta.demo_speed,
                "finger_range": self.meta.finger_range,
            }),
        }
    }

    fn config(&self) -> &SegDiffConfig {
        &self.meta.config
    }

    fn prepare_inference(
        &mut self,
        inference: &SegDiffInference,
        weights: &Path,
        data: &LoadData,
    ) -> Result<()> {
        self.inference_recon = Some(crate::segdiff::recon::resolve(
            self, inference, weights, data,
        )?);
        Ok(())
    }

    fn into_runtime(self, inference: SegDiffInference) -> Result<SegDiffPolicy> {
        SegDiffPolicy::new(self, inference)
    }
}
