//! What the policy integration tests share: training a registry policy on synthetic
//! episodes through its registry entry (the code `segbench train` runs), the dataset
//! fields a synthetic task does not have filled with fixed placeholders.

use std::path::Path;

use candle_core::Device;
use segbench_core::ObsLayout;
use segbench_policies::api::{PolicyEntry, TrainData, TrainOutput, TrainRequest};
use segbench_policies::common::error::Result;
use segbench_policies::samples::TrainEpisode;

/// What to train: the registry entry, its profile, `key = value` settings and the seed.
pub struct Job<'a> {
    pub entry: &'a PolicyEntry,
    pub profile: &'a str,
    pub sets: &'a [(String, String)],
    pub seed: u64,
}

/// Trains `job` on `episodes` of `layout` into `out` (a weights path whose directory exists).
pub fn train(
    job: &Job,
    episodes: &[TrainEpisode],
    layout: &ObsLayout,
    out: &Path,
) -> Result<TrainOutput> {
    let req = TrainRequest {
        data: TrainData {
            episodes,
            task: "synthetic-v0",
            obs_layout: layout,
            dataset_hash: "0000",
            device: &Device::Cpu,
        },
        profile: job.profile,
        config_toml: None,
        sets: job.sets,
        seed: job.seed,
        out,
    };
    (job.entry.train)(&req, &mut |_| {})
}
