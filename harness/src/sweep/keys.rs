//! Content keys of sweep jobs: the SHA-256 of canonical JSON (object keys sorted at every
//! depth, no whitespace) of everything that determines a job's output. A collection hashes
//! the task id, the demo count and the demo-seed scheme (an existing dataset its file's
//! SHA-256 and the demo count); a training job the policy, the fully resolved training
//! config, the dataset's key and the seed; an evaluation its training key, the task, the
//! sorted inference overrides and the rollout settings.

use sha2::{Digest, Sha256};

use crate::rollout::RolloutConfig;

/// Version of the key schemes; bump when what a key covers changes.
pub const KEY_VERSION: u32 = 1;

/// How demo seeds are drawn (part of the collection key): DESIGN.md "Seeds".
pub const DEMO_SEED_SCHEME: &str =
    "attempt i resets with env seed i from 0; successful episodes kept";

/// The first 16 hex digits of a key: the on-disk name of keyed artifacts.
pub fn short(key: &str) -> &str {
    &key[..key.len().min(16)]
}

/// Canonical JSON: object keys sorted at every depth, no whitespace.
pub fn canonical_json(v: &serde_json::Value) -> String {
    fn sorted(v: &serde_json::Value) -> serde_json::Value {
        match v {
            serde_json::Value::Object(m) => {
                let mut keys: Vec<&String> = m.keys().collect();
                keys.sort();
                let mut out = serde_json::Map::new();
                for k in keys {
                    out.insert(k.clone(), sorted(&m[k]));
                }
                serde_json::Value::Object(out)
            }
            serde_json::Value::Array(a) => serde_json::Value::Array(a.iter().map(sorted).collect()),
            other => other.clone(),
        }
    }
    sorted(v).to_string()
}

/// Hex SHA-256 of the canonical JSON of `v`.
pub fn hash_json(v: &serde_json::Value) -> String {
    hex::encode(Sha256::digest(canonical_json(v).as_bytes()))
}

/// Key of a demo collection.
pub fn collect_key(task: &str, n_demos: usize) -> String {
    hash_json(&serde_json::json!({
        "v": KEY_VERSION,
        "kind": "collect",
        "task": task,
        "n_demos": n_demos,
        "seeds": DEMO_SEED_SCHEME,
    }))
}

/// Key of `n_demos` demos taken from an existing dataset whose file has SHA-256 `file_sha256`
/// (the content, not the path: a moved file keeps its key, an edited one gets a new key).
pub fn dataset_key(file_sha256: &str, n_demos: usize) -> String {
    hash_json(&serde_json::json!({
        "v": KEY_VERSION,
        "kind": "dataset",
        "sha256": file_sha256,
        "n_demos": n_demos,
    }))
}

/// Key of a training job.
pub fn train_key(policy: &str, config: &serde_json::Value, dataset_key: &str, seed: u64) -> String {
    hash_json(&serde_json::json!({
        "v": KEY_VERSION,
        "kind": "train",
        "policy": policy,
        "config": config,
        "dataset": dataset_key,
        "seed": seed,
    }))
}

/// Key of an evaluation job (overrides are sorted here, whatever order they come in).
pub fn eval_key(
    train_key: &str,
    task: &str,
    overrides: &[(String, String)],
    rollout: &RolloutConfig,
) -> String {
    let mut o = overrides.to_vec();
    o.sort();
    hash_json(&serde_json::json!({
        "v": KEY_VERSION,
        "kind": "eval",
        "train": train_key,
        "task": task,
        "overrides": o,
        "rollout": rollout,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn canonical_json_sorts_keys() {
        let a = serde_json::json!({"b": 1, "a": {"d": [1, {"z": 0, "y": 1}], "c": 2}});
        assert_eq!(
            canonical_json(&a),
            r#"{"a":{"c":2,"d":[1,{"y":1,"z":0}]},"b":1}"#
        );
    }

    #[test]
    fn eval_key_ignores_override_order() {
        let r = RolloutConfig::default();
        let a = vec![
            ("eta".to_string(), "0".to_string()),
            ("mode".to_string(), "dte".to_string()),
        ];
        let b = vec![a[1].clone(), a[0].clone()];
        assert_eq!(eval_key("t", "x", &a, &r), eval_key("t", "x", &b, &r));
        assert_ne!(eval_key("t", "x", &a, &r), eval_key("t", "x", &a[..1], &r));
    }
}
