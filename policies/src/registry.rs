//! The policy registry: the table of every policy, and lookup / load by name.
//!
//! Adding a policy is one folder implementing the contract of [`crate::api`] plus one line
//! in [`POLICIES`]. Loading dispatches on the checkpoint sidecar's `policy` field. Only the
//! harness imports this table; policy modules import [`crate::api`].

use std::path::Path;

use candle_core::Device;

use segbench_core::Policy;

use crate::api::{LoadData, PolicyEntry};
use crate::common::checkpoint::{read_checkpoint_meta, CheckpointSidecar};
use crate::common::error::{EngineError, Result};

/// Every registered policy, one line each.
pub static POLICIES: &[PolicyEntry] = &[
    crate::segdiff::registry_entry(),
    crate::dp::registry_entry(),
    crate::act::registry_entry(),
    crate::bc::registry_entry(),
    crate::coa::registry_entry(),
];

/// Registered names.
pub fn policy_names() -> Vec<&'static str> {
    POLICIES.iter().map(|p| p.name).collect()
}

/// Every registered entry, in registry order.
pub fn entries() -> &'static [PolicyEntry] {
    POLICIES
}

/// Looks a policy up by name.
pub fn lookup(name: &str) -> Result<&'static PolicyEntry> {
    POLICIES
        .iter()
        .find(|p| p.name == name)
        .ok_or_else(|| EngineError::invalid("policy", name, policy_names().join(", ")))
}

/// Loads any checkpoint, dispatching on its sidecar's `policy` field.
pub fn load_checkpoint_policy(
    weights: &Path,
    overrides: &[(String, String)],
    device: &Device,
) -> Result<Box<dyn Policy>> {
    let name = checkpoint_policy_name(weights)?;
    (lookup(&name)?.load)(weights, overrides, device, &LoadData::default())
}

/// The `policy` field of a checkpoint's sidecar.
pub fn checkpoint_policy_name(weights: &Path) -> Result<String> {
    let side: CheckpointSidecar<serde_json::Value> = read_checkpoint_meta(weights)?;
    side.meta
        .get("policy")
        .and_then(|p| p.as_str())
        .map(str::to_string)
        .ok_or_else(|| EngineError::Checkpoint {
            path: weights.to_path_buf(),
            message: "sidecar has no `policy` field".into(),
        })
}
