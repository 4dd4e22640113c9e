//! ACT's hooks for `segbench bench policies`: the variant timed (exponential temporal
//! ensembling, m 0.01) and the PyTorch reference spec of a checkpoint.

use std::path::Path;

use crate::act::model::{ActMeta, POLICY_NAME};
use crate::api::{BenchHooks, BenchVariant, TorchWorkload};
use crate::common::error::{EngineError, Result};

/// The hooks of the registry line.
pub static BENCH: BenchHooks = BenchHooks {
    train_sets: &[],
    variants,
    torch_spec,
};

fn variants(_size: &str) -> Result<Vec<BenchVariant>> {
    Ok(vec![BenchVariant::new(
        "te",
        "exp. TE (m 0.01)",
        &[("temporal_ensembling", "true".into())],
        Some(TorchWorkload::ActDecode),
    )])
}

fn torch_spec(weights: &Path) -> Result<serde_json::Value> {
    let meta: ActMeta = crate::common::checkpoint::load_sidecar(weights, POLICY_NAME)?;
    let j = |v: serde_json::Result<serde_json::Value>| {
        v.map_err(|e| EngineError::invalid("torch spec", e, "serialisable config"))
    };
    Ok(serde_json::json!({
        "net": j(serde_json::to_value(&meta.config.net))?,
        "tokens": j(serde_json::to_value(&meta.tokens))?,
        "kl_weight": meta.config.kl_weight,
        "optim": j(serde_json::to_value(&meta.config.optim))?,
    }))
}
