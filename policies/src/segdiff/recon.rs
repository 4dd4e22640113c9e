//! The DTE threshold at the inference settings in use (paper, "DTE Threshold Analysis":
//! delta is a statistic of the training set's DDIM reconstruction RMSE, which depends on
//! the inversion and sampling steps). A checkpoint stores the statistics measured at its
//! training profile's IS / SS; an evaluation at another pair measures them again at load,
//! over the same training samples (the training config's `recon.max_samples` cap, 0 = every
//! sample), and caches them beside the weights (`<weights stem>.recon.json`, replaced
//! atomically), keyed by the weights' and the dataset's hashes, the cap and the pair, so the
//! next evaluation of that model at that pair reads them instead.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::api::LoadData;
use crate::common::checkpoint::{read_checkpoint_meta, write_atomic};
use crate::common::error::{EngineError, Result};
use crate::segdiff::config::{ReconStats, SegDiffInference};
use crate::segdiff::model::{reconstruction_rmse, training_samples, SegDiffModel};

/// `format` of a cache file.
pub const RECON_CACHE_FORMAT: &str = "segbench.segdiff.recon/1";

/// Where the statistics in use came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReconSource {
    /// The checkpoint's own (measured after training, at the training IS / SS).
    Checkpoint,
    /// The cache beside the weights.
    Cache,
    /// Measured at this load (and written to the cache).
    Computed,
}

/// The statistics delta is resolved from, and their origin.
#[derive(Debug, Clone, PartialEq)]
pub struct InferenceRecon {
    /// The statistics.
    pub stats: ReconStats,
    /// Where they came from.
    pub source: ReconSource,
}

/// One cached measurement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReconCacheEntry {
    /// SHA-256 of the weights measured (a model retrained into the same directory gets
    /// new entries, never the old model's).
    pub weights_sha256: String,
    /// SHA-256 of the training demo file (the checkpoint's `dataset_hash`).
    pub dataset_hash: String,
    /// The sample cap measured with (0 = every training sample).
    pub max_samples: usize,
    /// The statistics (with their IS / SS).
    pub stats: ReconStats,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ReconCacheFile {
    format: String,
    entries: Vec<ReconCacheEntry>,
}

/// The cache file of a checkpoint: `model.safetensors` -> `model.recon.json`.
pub fn cache_path(weights: &Path) -> PathBuf {
    weights.with_extension("recon.json")
}

/// The cached entries of `path` (none when the file does not exist).
pub fn read_cache(path: &Path) -> Result<Vec<ReconCacheEntry>> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(source) => {
            return Err(EngineError::Io {
                path: path.to_path_buf(),
                source,
            })
        }
    };
    let file: ReconCacheFile =
        serde_json::from_slice(&bytes).map_err(|e| EngineError::Checkpoint {
            path: path.to_path_buf(),
            message: format!("reconstruction cache unreadable ({e}); delete it to measure again"),
        })?;
    if file.format != RECON_CACHE_FORMAT {
        return Err(EngineError::Checkpoint {
            path: path.to_path_buf(),
            message: format!(
                "reconstruction cache format `{}` (accepted: {RECON_CACHE_FORMAT}); delete it to measure again",
                file.format
            ),
        });
    }
    Ok(file.entries)
}

/// Adds (or replaces) `entry` in the cache at `path`, atomically.
fn store(path: &Path, entry: ReconCacheEntry) -> Result<()> {
    let mut entries = read_cache(path)?;
    entries.retain(|e| !same_key(e, &entry));
    entries.push(entry);
    let file = ReconCacheFile {
        format: RECON_CACHE_FORMAT.into(),
        entries,
    };
    let json = serde_json::to_vec_pretty(&file).map_err(|source| EngineError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    write_atomic(path, &json)
}

fn same_key(a: &ReconCacheEntry, b: &ReconCacheEntry) -> bool {
    a.weights_sha256 == b.weights_sha256
        && a.dataset_hash == b.dataset_hash
        && a.max_samples == b.max_samples
        && a.stats.inversion_steps == b.stats.inversion_steps
        && a.stats.sampling_steps == b.stats.sampling_steps
}

/// Measures the reconstruction statistics of `model` at `(is, ss)` over its training
/// samples rebuilt from `episodes` exactly as training built them.
pub fn measure(
    model: &SegDiffModel,
    episodes: &[crate::samples::TrainEpisode],
    is: usize,
    ss: usize,
) -> Result<ReconStats> {
    let cfg = &model.meta.config;
    let samples = training_samples(cfg, episodes, &model.meta.obs_layout)?;
    if samples.n != model.meta.train_samples {
        return Err(EngineError::invalid(
            "training demonstrations",
            format!("{} samples", samples.n),
            format!(
                "the {} samples the model was trained on (another dataset or demo count?)",
                model.meta.train_samples
            ),
        ));
    }
    let values = reconstruction_rmse(
        &model.model,
        &samples,
        cfg.recon.max_samples,
        cfg.recon.batch_size,
        is,
        ss,
    )?;
    Ok(ReconStats::from_values(&values.rmse, is, ss))
}

/// The statistics for `inference`: the checkpoint's when its IS / SS match (or delta is a
/// fixed number), else the cache's, else measured now from `data`'s demos and cached.
pub fn resolve(
    model: &SegDiffModel,
    inference: &SegDiffInference,
    weights: &Path,
    data: &LoadData,
) -> Result<InferenceRecon> {
    let stored = &model.meta.recon;
    let (is, ss) = (inference.inversion_steps, inference.sampling_steps);
    let fixed = matches!(inference.delta, crate::segdiff::config::DeltaSpec::Value(_));
    if fixed || (stored.inversion_steps, stored.sampling_steps) == (is, ss) {
        return Ok(InferenceRecon {
            stats: stored.clone(),
            source: ReconSource::Checkpoint,
        });
    }
    let path = cache_path(weights);
    let key = ReconCacheEntry {
        weights_sha256: read_checkpoint_meta::<serde_json::Value>(weights)?.weights_sha256,
        dataset_hash: model.meta.dataset_hash.clone(),
        max_samples: model.meta.config.recon.max_samples,
        stats: ReconStats {
            inversion_steps: is,
            sampling_steps: ss,
            ..Default::default()
        },
    };
    if let Some(hit) = read_cache(&path)?.into_iter().find(|e| same_key(e, &key)) {
        return Ok(InferenceRecon {
            stats: hit.stats,
            source: ReconSource::Cache,
        });
    }
    let demos = data.demos.ok_or_else(|| {
        EngineError::invalid(
            "SegDiff delta",
            format!(
                "`{}` at IS {is} / SS {ss} (the checkpoint measured IS {} / SS {})",
                inference.delta, stored.inversion_steps, stored.sampling_steps
            ),
            "the training demos to measure it at this IS / SS (`segbench eval --demos FILE`, \
             or a train_info.json beside the checkpoint naming a readable file), a cached \
             measurement, or a fixed `delta` value",
        )
    })?;
    let episodes = demos()?;
    let stats = measure(model, &episodes, is, ss)?;
    store(
        &path,
        ReconCacheEntry {
            stats: stats.clone(),
            ..key
        },
    )?;
    Ok(InferenceRecon {
        stats,
        source: ReconSource::Computed,
    })
}
