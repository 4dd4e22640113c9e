//! DP's hooks for `segbench bench policies`: the variants timed (without and with vanilla
//! temporal ensembling, at the profile's SS) and the PyTorch reference spec of a checkpoint.

use std::path::Path;

use crate::api::{BenchHooks, BenchVariant, RegistryConfig, TorchWorkload};
use crate::common::error::Result;
use crate::dp::config::DpConfig;
use crate::dp::model::{DpMeta, POLICY_NAME};

/// The hooks of the registry line.
pub static BENCH: BenchHooks = BenchHooks {
    // A fixed step count: `epochs` would override the bench's `train_steps`.
    train_sets: &[("epochs", "null")],
    variants,
    torch_spec,
};

fn variants(size: &str) -> Result<Vec<BenchVariant>> {
    let c = DpConfig::named_profile(size)?;
    let ss = c.inference.sampling_steps;
    let ta = c.inference.n_action_steps;
    let w = Some(TorchWorkload::DpSample { sampling_steps: ss });
    Ok(vec![
        BenchVariant::new(
            "wo_te",
            format!("w/o TE (SS {ss}, Ta {ta})"),
            &[("temporal_ensembling", "false".into())],
            w.clone(),
        ),
        BenchVariant::new(
            "w_te",
            format!("w/ TE (SS {ss})"),
            &[("temporal_ensembling", "true".into())],
            w,
        ),
    ])
}

fn torch_spec(weights: &Path) -> Result<serde_json::Value> {
    let meta: DpMeta = crate::common::checkpoint::load_sidecar(weights, POLICY_NAME)?;
    meta.model.torch_spec(&meta.config.train)
}
