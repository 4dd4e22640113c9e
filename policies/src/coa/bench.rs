//! CoA's hooks for `segbench bench policies`: the variants timed and the PyTorch reference
//! spec of a checkpoint. Two variants: the stored settings (dynamic stopping, the latency a
//! user sees; chain lengths vary with the state, so no reference can run the same work)
//! and fixed-length chains (`dynamic_stop = false`: every prediction generates the trained
//! chain length), which `scripts/torch_reference.py` repeats step for step for the ratio.

use std::path::Path;

use crate::api::{BenchHooks, BenchVariant, TorchWorkload};
use crate::coa::model::{CoaMeta, POLICY_NAME};
use crate::common::error::{EngineError, Result};

/// The hooks of the registry line.
pub static BENCH: BenchHooks = BenchHooks {
    train_sets: &[],
    variants,
    torch_spec,
};

fn variants(_size: &str) -> Result<Vec<BenchVariant>> {
    Ok(vec![
        BenchVariant::new("default", "dynamic stop (stored settings)", &[], None),
        BenchVariant::new(
            "full_chain",
            "full chains (no stop rule)",
            &[("dynamic_stop", "false".into())],
            Some(TorchWorkload::CoaChain),
        ),
    ])
}

fn torch_spec(weights: &Path) -> Result<serde_json::Value> {
    let meta: CoaMeta = crate::common::checkpoint::load_sidecar(weights, POLICY_NAME)?;
    let j = |v: serde_json::Result<serde_json::Value>| {
        v.map_err(|e| EngineError::invalid("torch spec", e, "serialisable config"))
    };
    Ok(serde_json::json!({
        "net": j(serde_json::to_value(&meta.config.net))?,
        "tokens": j(serde_json::to_value(&meta.tokens))?,
        "latent_weight": meta.config.latent_weight,
        "optim": j(serde_json::to_value(&meta.config.optim))?,
    }))
}
