//! The policy registry: one table of every policy with its trainer and loader.
//!
//! Adding a policy is one module plus one line in [`POLICIES`]. Training takes a profile
//! (`quick` / `paper`), an optional TOML file and dotted `key=value` overrides, resolved into
//! the policy's serde config (unknown keys are errors naming the key). Loading dispatches on
//! the checkpoint sidecar's `policy` field, and inference-only overrides (`mode`, `eta`,
//! `delta`, ...) apply without retraining.

use std::path::{Path, PathBuf};

use candle_core::Device;
use serde::de::DeserializeOwned;
use serde::Serialize;

use segbench_core::{ObsLayout, Policy};

use crate::common::checkpoint::{read_checkpoint_meta, CheckpointSidecar};
use crate::common::error::{EngineError, Result};
use crate::cond_model::TrainProgress;
use crate::segdiff::samples::TrainEpisode;

/// Everything a trainer needs.
pub struct TrainRequest<'a> {
    /// Demonstrations.
    pub episodes: &'a [TrainEpisode],
    /// Task id.
    pub task: &'a str,
    /// Observation layout of the task.
    pub obs_layout: &'a ObsLayout,
    /// SHA-256 of the demo file.
    pub dataset_hash: &'a str,
    /// `quick` or `paper`.
    pub profile: &'a str,
    /// Optional TOML text overriding the profile.
    pub config_toml: Option<&'a str>,
    /// Dotted `key=value` overrides applied last.
    pub sets: &'a [(String, String)],
    /// Training seed (overrides the config's).
    pub seed: u64,
    /// Where to write the weights (`.safetensors`; sidecar next to it).
    pub out: &'a Path,
    /// Device.
    pub device: &'a Device,
}

/// What a trainer returns.
#[derive(Debug, Clone)]
pub struct TrainOutput {
    /// Weights path written.
    pub weights: PathBuf,
    /// Resolved config as JSON (written next to results).
    pub resolved_config: serde_json::Value,
    /// Short summary (final loss, sample count, policy-specific statistics).
    pub summary: serde_json::Value,
    /// Per-sample reconstruction RMSE `(sample, rmse)` (SegDiff only).
    pub recon: Vec<(usize, f32)>,
}

/// Trains and saves a checkpoint, reporting progress.
pub type TrainFn = fn(&TrainRequest, &mut dyn FnMut(TrainProgress)) -> Result<TrainOutput>;
/// Loads a checkpoint with inference overrides.
pub type LoadFn = fn(&Path, &[(String, String)], &Device) -> Result<Box<dyn Policy>>;
/// Resolves `(profile, toml, overrides, seed)` into the training config as JSON.
pub type ResolveFn = fn(&str, Option<&str>, &[(String, String)], u64) -> Result<serde_json::Value>;

/// One registered policy.
pub struct PolicyEntry {
    /// Registry name (`segdiff`, `dp`, `act`).
    pub name: &'static str,
    /// One-line description.
    pub about: &'static str,
    /// Trains and saves a checkpoint.
    pub train: TrainFn,
    /// Loads a checkpoint with inference overrides.
    pub load: LoadFn,
    /// The resolved config of a profile + overrides, as JSON (for hashing and `--dry-run`).
    pub resolve: ResolveFn,
}

impl std::fmt::Debug for PolicyEntry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PolicyEntry")
            .field("name", &self.name)
            .field("about", &self.about)
            .finish_non_exhaustive()
    }
}

/// Every registered policy, one line each.
pub static POLICIES: &[PolicyEntry] = &[
    crate::segdiff::registry_entry(),
    crate::dp::registry_entry(),
    crate::act::registry_entry(),
];

/// Registered names.
pub fn policy_names() -> Vec<&'static str> {
    POLICIES.iter().map(|p| p.name).collect()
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
    (lookup(&name)?.load)(weights, overrides, device)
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

/// A policy's training config as the registry resolves it: a named profile, then a TOML
/// file, then dotted overrides, then the run's seed, then the config's own checks.
pub trait RegistryConfig: Serialize + DeserializeOwned {
    /// The named profile (`quick` / `paper`); an unknown name is an error naming both.
    fn named_profile(name: &str) -> Result<Self>;
    /// Sets the seed of weight initialisation and every training draw.
    fn set_seed(&mut self, seed: u64);
    /// Checks the config's invariants.
    fn check(&self) -> Result<()>;
}

/// A policy's inference settings, which checkpoints store and `--set key=value` overrides
/// (without retraining) at load time.
pub trait InferenceOverrides: Clone {
    /// Sets one field by its key; unknown keys and bad values are errors naming them.
    fn override_key(&mut self, key: &str, value: &str) -> Result<()>;
}

/// `profile` + `config_toml` + `sets`, with `seed`, checked (see [`RegistryConfig`]).
pub fn resolve_profile<C: RegistryConfig>(
    profile: &str,
    config_toml: Option<&str>,
    sets: &[(String, String)],
    seed: u64,
) -> Result<C> {
    let mut c: C = resolve_config(&C::named_profile(profile)?, config_toml, sets)?;
    c.set_seed(seed);
    c.check()?;
    Ok(c)
}

/// [`resolve_profile`] as JSON: every policy's [`ResolveFn`].
pub fn resolve_json<C: RegistryConfig>(
    profile: &str,
    config_toml: Option<&str>,
    sets: &[(String, String)],
    seed: u64,
) -> Result<serde_json::Value> {
    config_json(&resolve_profile::<C>(profile, config_toml, sets, seed)?)
}

/// A config as JSON (the resolved config written next to results).
pub fn config_json<T: Serialize>(config: &T) -> Result<serde_json::Value> {
    serde_json::to_value(config).map_err(|e| json_err("config", e))
}

/// A checkpoint's stored inference settings with the load-time `overrides` applied in order.
pub fn with_overrides<I: InferenceOverrides>(
    stored: &I,
    overrides: &[(String, String)],
) -> Result<I> {
    let mut inf = stored.clone();
    for (k, v) in overrides {
        inf.override_key(k, v)?;
    }
    Ok(inf)
}

/// Resolves a config: `base`, then the TOML text's fields, then dotted overrides.
///
/// Unknown keys are errors (the config types deny unknown fields); override values are
/// parsed as TOML/JSON scalars when they look like numbers, booleans or arrays, else taken
/// as strings.
pub fn resolve_config<C: Serialize + DeserializeOwned>(
    base: &C,
    config_toml: Option<&str>,
    sets: &[(String, String)],
) -> Result<C> {
    let mut v = serde_json::to_value(base).map_err(|e| json_err("config", e))?;
    if let Some(text) = config_toml {
        let t: toml::Value = toml::from_str(text)
            .map_err(|e| EngineError::invalid("config file", e.message(), "valid TOML"))?;
        let j = serde_json::to_value(t).map_err(|e| json_err("config file", e))?;
        merge(&mut v, j);
    }
    for (k, val) in sets {
        set_path(&mut v, k, parse_scalar(val))?;
    }
    serde_json::from_value(v)
        .map_err(|e| EngineError::invalid("config", e, "fields of the policy config"))
}

fn json_err(what: &str, e: serde_json::Error) -> EngineError {
    EngineError::invalid(what, e, "serialisable config")
}

fn merge(dst: &mut serde_json::Value, src: serde_json::Value) {
    match (dst, src) {
        (serde_json::Value::Object(d), serde_json::Value::Object(s)) => {
            for (k, v) in s {
                match d.get_mut(&k) {
                    // A tagged table (`kind = ...`) switching kind replaces the whole table.
                    Some(existing)
                        if existing.is_object()
                            && v.is_object()
                            && (v.get("kind").is_none()
                                || v.get("kind") == existing.get("kind")) =>
                    {
                        merge(existing, v)
                    }
                    _ => {
                        d.insert(k, v);
                    }
                }
            }
        }
        (d, s) => *d = s,
    }
}

fn parse_scalar(s: &str) -> serde_json::Value {
    if let Ok(v) = serde_json::from_str::<serde_json::Value>(s) {
        return v;
    }
    serde_json::Value::String(s.to_string())
}

fn set_path(v: &mut serde_json::Value, path: &str, value: serde_json::Value) -> Result<()> {
    let mut cur = v;
    let parts: Vec<&str> = path.split('.').collect();
    for (i, p) in parts.iter().enumerate() {
        let obj = cur.as_object_mut().ok_or_else(|| {
            EngineError::invalid(
                "override key",
                path,
                "a dotted path into the config's tables",
            )
        })?;
        if i + 1 == parts.len() {
            if !obj.contains_key(*p) {
                let known: Vec<&str> = obj.keys().map(|k| k.as_str()).collect();
                return Err(EngineError::invalid("override key", path, known.join(", ")));
            }
            obj.insert(p.to_string(), value);
            return Ok(());
        }
        let known: Vec<String> = obj.keys().cloned().collect();
        cur = obj
            .get_mut(*p)
            .ok_or_else(|| EngineError::invalid("override key", path, known.join(", ")))?;
    }
    Ok(())
}

/// Parses `key=value` strings.
pub fn parse_sets(items: &[String]) -> Result<Vec<(String, String)>> {
    items
        .iter()
        .map(|s| {
            s.split_once('=')
                .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
                .ok_or_else(|| EngineError::invalid("override", s, "key=value"))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::segdiff::SegDiffConfig;

    #[test]
    fn overrides_and_unknown_keys() {
        let base = SegDiffConfig::quick();
        let sets = vec![
            ("interp_len".to_string(), "10".to_string()),
            ("inference.eta".to_string(), "0.5".to_string()),
            ("inference.delta".to_string(), "p99".to_string()),
        ];
        let c: SegDiffConfig = resolve_config(&base, None, &sets).unwrap();
        assert_eq!(c.interp_len, 10);
        assert_eq!(c.inference.eta, 0.5);
        let bad = vec![("inference.bogus".to_string(), "1".to_string())];
        let err = resolve_config(&base, None, &bad).unwrap_err().to_string();
        assert!(
            err.contains("inference.bogus") && err.contains("eta"),
            "{err}"
        );
        let toml = "batch_size = 32\n[inference]\nmode = \"rand\"\n";
        let c: SegDiffConfig = resolve_config(&base, Some(toml), &[]).unwrap();
        assert_eq!(c.batch_size, 32);
        let err = resolve_config::<SegDiffConfig>(&base, Some("nope = 1"), &[])
            .unwrap_err()
            .to_string();
        assert!(err.contains("nope"), "{err}");
        assert!(lookup("bogus").unwrap_err().to_string().contains("segdiff"));
    }
}
