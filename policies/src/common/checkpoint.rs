//! Checkpoints: safetensors weights plus a JSON sidecar, both written atomically.
//!
//! `model.safetensors` holds every parameter of a [`ParamStore`] (f32, little endian);
//! `model.json` (same stem, see [`sidecar_path`]) holds a [`CheckpointSidecar`]: format tag,
//! the SHA-256 of the weights file, every tensor's shape, framework versions and arbitrary
//! caller metadata (policy type, resolved config, normalizer, statistics, dataset hash).
//! Each file is written to a temporary name in the same directory, synced and renamed, so
//! a crash never leaves a half-written file under the final name; a crash between the two
//! renames leaves a pair whose hashes disagree, which [`load_checkpoint`] reports. The
//! sidecar carries its own SHA-256 as its last field (`sidecar_sha256`, over the file's
//! text without that field), checked before the JSON is parsed, so a flipped digit in a
//! normaliser statistic is an error rather than a quietly different policy.
//! Loading validates everything before touching the model: missing files,
//! truncated/corrupt safetensors, and tensors missing, unexpected, of the wrong dtype or
//! shape are errors that name the tensor.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use candle_core::Tensor;
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::common::error::{EngineError, Result};
use crate::common::params::ParamStore;

/// Format tag written into every sidecar.
pub const CHECKPOINT_FORMAT: &str = "segbench-checkpoint-v1";

/// The JSON sidecar next to a weights file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointSidecar<M> {
    /// Always [`CHECKPOINT_FORMAT`].
    pub format: String,
    /// File name (no directory) of the weights file this sidecar describes.
    pub weights_file: String,
    /// Hex SHA-256 of the weights file.
    pub weights_sha256: String,
    /// Shape of every tensor, by name.
    pub tensors: BTreeMap<String, Vec<usize>>,
    /// Versions of the software that wrote it (`segbench-policies`, `candle`, `safetensors`).
    pub framework: BTreeMap<String, String>,
    /// Caller metadata.
    pub meta: M,
}

/// The sidecar's self-checksum field, always written last.
pub const SIDECAR_SHA_FIELD: &str = "sidecar_sha256";

/// Appends the self-checksum to pretty JSON text `t` (which ends in `\n}`): the SHA-256 of
/// `t` as a last field.
fn seal_sidecar(t: &[u8]) -> Vec<u8> {
    let body = t.strip_suffix(b"\n}").unwrap_or(t);
    let sha = hex::encode(Sha256::digest(t));
    let mut out = body.to_vec();
    out.extend_from_slice(format!(",\n  \"{SIDECAR_SHA_FIELD}\": \"{sha}\"\n}}").as_bytes());
    out
}

/// The text [`seal_sidecar`] sealed, verified: `Ok(Some(text))` for a sealed sidecar whose
/// digest matches, `Ok(None)` for one without the field (older checkpoints), an error
/// message otherwise.
fn unseal_sidecar(b: &[u8]) -> std::result::Result<Option<Vec<u8>>, String> {
    let head = format!(",\n  \"{SIDECAR_SHA_FIELD}\": \"");
    let tail = b"\"\n}";
    let suffix_len = head.len() + 64 + tail.len();
    let sealed = b.len() >= suffix_len && {
        let s = &b[b.len() - suffix_len..];
        s.starts_with(head.as_bytes()) && s.ends_with(tail)
    };
    if !sealed {
        let mentions = b
            .windows(SIDECAR_SHA_FIELD.len())
            .any(|w| w == SIDECAR_SHA_FIELD.as_bytes());
        return if mentions {
            Err(format!(
                "its `{SIDECAR_SHA_FIELD}` checksum is not where segbench wrote it (the file was \
                 edited or reformatted); to accept an intended edit, remove that field"
            ))
        } else {
            Ok(None)
        };
    }
    let cut = b.len() - suffix_len;
    let want = String::from_utf8_lossy(&b[cut + head.len()..cut + head.len() + 64]).into_owned();
    let mut text = b[..cut].to_vec();
    text.extend_from_slice(b"\n}");
    let got = hex::encode(Sha256::digest(&text));
    if got != want {
        return Err(format!(
            "SHA-256 {got} differs from its recorded {want} (corrupt, or edited; to accept an \
             intended edit, remove the `{SIDECAR_SHA_FIELD}` field)"
        ));
    }
    Ok(Some(text))
}

/// The sidecar path of a weights path: same directory and stem, extension `json`.
pub fn sidecar_path(weights: &Path) -> PathBuf {
    weights.with_extension("json")
}

/// The ML framework versions a checkpoint records (and the HTML report prints).
pub fn framework_versions() -> BTreeMap<String, String> {
    BTreeMap::from([
        (
            "segbench-policies".to_string(),
            env!("CARGO_PKG_VERSION").to_string(),
        ),
        // The versions pinned in the workspace's [workspace.dependencies].
        ("candle".to_string(), "0.11".to_string()),
        ("safetensors".to_string(), "0.8".to_string()),
    ])
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> EngineError + '_ {
    move |source| EngineError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `bytes` to `path` atomically (`segbench_core::files::write_atomic`).
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    if path.file_name().is_none() {
        return Err(EngineError::Checkpoint {
            path: path.to_path_buf(),
            message: "path has no file name".to_string(),
        });
    }
    segbench_core::files::check_replaceable(path).map_err(|message| EngineError::Checkpoint {
        path: path.to_path_buf(),
        message,
    })?;
    segbench_core::files::write_atomic(path, bytes).map_err(io_err(path))
}

/// Saves every parameter of `params` to `weights` and `meta` to its sidecar, atomically.
pub fn save_checkpoint<M: Serialize>(weights: &Path, params: &ParamStore, meta: &M) -> Result<()> {
    let host = params.to_host()?;
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = host
        .into_iter()
        .map(|(n, shape, vals)| {
            let b = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
            (n, shape, b)
        })
        .collect();
    let mut views = Vec::with_capacity(bytes.len());
    for (n, shape, b) in &bytes {
        let view = TensorView::new(Dtype::F32, shape.clone(), b).map_err(|e| {
            EngineError::CheckpointTensor {
                path: weights.to_path_buf(),
                tensor: n.clone(),
                message: e.to_string(),
            }
        })?;
        views.push((n.as_str(), view));
    }
    let file = safetensors::serialize(views, None).map_err(|e| EngineError::Checkpoint {
        path: weights.to_path_buf(),
        message: format!("serialising: {e}"),
    })?;
    let sidecar = CheckpointSidecar {
        format: CHECKPOINT_FORMAT.to_string(),
        weights_file: weights
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default(),
        weights_sha256: hex::encode(Sha256::digest(&file)),
        tensors: bytes
            .iter()
            .map(|(n, s, _)| (n.clone(), s.clone()))
            .collect(),
        framework: framework_versions(),
        meta,
    };
    let side = sidecar_path(weights);
    let json = serde_json::to_vec_pretty(&sidecar).map_err(|source| EngineError::Json {
        path: side.clone(),
        source,
    })?;
    write_atomic(weights, &file)?;
    write_atomic(&side, &seal_sidecar(&json))
}

fn read_file(path: &Path, what: &str) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|source| {
        if source.kind() == std::io::ErrorKind::NotFound {
            EngineError::Checkpoint {
                path: path.to_path_buf(),
                message: format!("{what} file does not exist"),
            }
        } else {
            EngineError::Io {
                path: path.to_path_buf(),
                source,
            }
        }
    })
}

/// Reads the sidecar of `weights` with caller metadata of type `M`.
pub fn read_checkpoint_meta<M: DeserializeOwned>(weights: &Path) -> Result<CheckpointSidecar<M>> {
    let side = sidecar_path(weights);
    let bytes = read_file(&side, "sidecar")?;
    let bytes = match unseal_sidecar(&bytes) {
        Ok(Some(text)) => text,
        Ok(None) => bytes,
        Err(message) => {
            return Err(EngineError::Checkpoint {
                path: side,
                message,
            })
        }
    };
    let sidecar: CheckpointSidecar<M> =
        serde_json::from_slice(&bytes).map_err(|source| EngineError::Json {
            path: side.clone(),
            source,
        })?;
    if sidecar.format != CHECKPOINT_FORMAT {
        return Err(EngineError::Checkpoint {
            path: side,
            message: format!(
                "format `{}` is not supported (accepted: {CHECKPOINT_FORMAT})",
                sidecar.format
            ),
        });
    }
    Ok(sidecar)
}

/// The sidecar metadata of a checkpoint of `policy`, typed: the sidecar is read once, its
/// `policy` field must be `policy` (another policy's checkpoint is an error naming both),
/// and the rest must match this version's metadata type `M` (an error naming the field).
pub fn load_sidecar<M: DeserializeOwned>(weights: &Path, policy: &str) -> Result<M> {
    let side: CheckpointSidecar<serde_json::Value> = read_checkpoint_meta(weights)?;
    let found = side
        .meta
        .get("policy")
        .and_then(|p| p.as_str())
        .unwrap_or("<none>");
    if found != policy {
        return Err(EngineError::Checkpoint {
            path: weights.to_path_buf(),
            message: format!("checkpoint is for policy `{found}`, not `{policy}`"),
        });
    }
    serde_json::from_value(side.meta).map_err(|e| EngineError::Checkpoint {
        path: weights.to_path_buf(),
        message: format!("sidecar metadata does not match this version's `{policy}` config: {e}"),
    })
}

/// Loads `weights` into `params` after checking it against its sidecar (hash) and against
/// the model (every name present, no extra tensor, f32, same shape). Nothing is written
/// into `params` unless every check passes.
pub fn load_checkpoint(weights: &Path, params: &ParamStore) -> Result<()> {
    let sidecar: CheckpointSidecar<serde_json::Value> = read_checkpoint_meta(weights)?;
    let bytes = read_file(weights, "weights")?;
    let sha = hex::encode(Sha256::digest(&bytes));
    if sha != sidecar.weights_sha256 {
        return Err(EngineError::Checkpoint {
            path: weights.to_path_buf(),
            message: format!(
                "SHA-256 {sha} differs from the sidecar's {} (truncated, corrupt, or from another save)",
                sidecar.weights_sha256
            ),
        });
    }
    load_weights_bytes(weights, &bytes, params)
}

/// Loads a bare safetensors file (no sidecar needed) into `params`, with the same model checks.
pub fn load_weights(weights: &Path, params: &ParamStore) -> Result<()> {
    let bytes = read_file(weights, "weights")?;
    load_weights_bytes(weights, &bytes, params)
}

fn load_weights_bytes(path: &Path, bytes: &[u8], params: &ParamStore) -> Result<()> {
    let st = SafeTensors::deserialize(bytes).map_err(|e| EngineError::Checkpoint {
        path: path.to_path_buf(),
        message: format!("not a readable safetensors file (truncated or corrupt?): {e}"),
    })?;
    let tensor_err = |name: &str, message: String| EngineError::CheckpointTensor {
        path: path.to_path_buf(),
        tensor: name.to_string(),
        message,
    };
    let mut staged = Vec::with_capacity(params.len());
    for (name, var) in params.iter() {
        let view = st
            .tensor(name)
            .map_err(|_| tensor_err(name, "missing from the checkpoint".to_string()))?;
        if view.dtype() != Dtype::F32 {
            return Err(tensor_err(
                name,
                format!("dtype {:?} (accepted: F32)", view.dtype()),
            ));
        }
        if view.shape() != var.dims() {
            return Err(tensor_err(
                name,
                format!(
                    "shape {:?} in the checkpoint, {:?} in the model",
                    view.shape(),
                    var.dims()
                ),
            ));
        }
        let vals: Vec<f32> = view
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        let t = Tensor::from_vec(vals, view.shape(), params.device())?;
        staged.push((var.clone(), t));
    }
    let mut extra: Vec<&str> = st
        .names()
        .into_iter()
        .filter(|n| params.get(n).is_none())
        .collect();
    extra.sort_unstable();
    if let Some(first) = extra.first() {
        return Err(tensor_err(
            first,
            format!(
                "not a parameter of the model ({} unexpected tensor(s): {})",
                extra.len(),
                extra.join(", ")
            ),
        ));
    }
    for (var, t) in staged {
        var.set(&t)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::common::params::Init;
    use candle_core::Device;

    fn store(seed: u64, bias_len: usize) -> ParamStore {
        let mut s = ParamStore::new(&Device::Cpu);
        let mut pb = s.builder(seed);
        pb.get("a.weight", &[3, 2], Init::Normal { std: 1.0 }, true)
            .unwrap();
        pb.get("a.bias", &[bias_len], Init::Normal { std: 1.0 }, false)
            .unwrap();
        s
    }

    #[test]
    fn round_trip_and_meta() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("model.safetensors");
        let a = store(1, 3);
        save_checkpoint(&path, &a, &serde_json::json!({"policy": "test", "k": 3})).unwrap();
        assert!(sidecar_path(&path).exists());
        let b = store(2, 3);
        assert_ne!(a.to_host().unwrap(), b.to_host().unwrap());
        load_checkpoint(&path, &b).unwrap();
        assert_eq!(a.to_host().unwrap(), b.to_host().unwrap());
        let meta: CheckpointSidecar<serde_json::Value> = read_checkpoint_meta(&path).unwrap();
        assert_eq!(meta.meta["policy"], "test");
        assert_eq!(meta.tensors["a.weight"], vec![3, 2]);
        // No temporary files left behind.
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names.len(), 2, "{names:?}");
    }

    #[test]
    fn the_sidecar_checks_its_own_checksum_before_parsing() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("model.safetensors");
        save_checkpoint(
            &path,
            &store(1, 3),
            &serde_json::json!({"policy": "t", "x": 0.25}),
        )
        .unwrap();
        let side = sidecar_path(&path);
        let text = std::fs::read_to_string(&side).unwrap();
        assert!(text.trim_end().ends_with('}'), "{text}");
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(v[SIDECAR_SHA_FIELD].as_str().unwrap().len(), 64);
        // A flipped digit in the metadata is caught, naming the file.
        std::fs::write(&side, text.replace("0.25", "0.26")).unwrap();
        let e = read_checkpoint_meta::<serde_json::Value>(&path)
            .unwrap_err()
            .to_string();
        assert!(e.contains("model.json") && e.contains("differs"), "{e}");
        // Reformatted with the field kept: refused, saying how to accept an edit.
        let mut edited = v.clone();
        edited["meta"]["x"] = serde_json::json!(0.5);
        std::fs::write(&side, edited.to_string()).unwrap();
        let e = read_checkpoint_meta::<serde_json::Value>(&path)
            .unwrap_err()
            .to_string();
        assert!(e.contains("remove that field"), "{e}");
        // Without the field (an accepted edit, or an older checkpoint) it loads.
        edited.as_object_mut().unwrap().remove(SIDECAR_SHA_FIELD);
        std::fs::write(&side, edited.to_string()).unwrap();
        let m = read_checkpoint_meta::<serde_json::Value>(&path).unwrap();
        assert_eq!(m.meta["x"], 0.5);
        load_checkpoint(&path, &store(2, 3)).unwrap();
    }

    #[test]
    fn load_errors_name_the_problem() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.safetensors");
        let err = load_checkpoint(&path, &store(0, 3))
            .unwrap_err()
            .to_string();
        assert!(err.contains("does not exist"), "{err}");

        save_checkpoint(&path, &store(1, 3), &()).unwrap();
        let err = load_checkpoint(&path, &store(0, 4))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("a.bias") && err.contains("[3]") && err.contains("[4]"),
            "{err}"
        );

        let mut bigger = store(0, 3);
        bigger
            .builder(0)
            .get("b.weight", &[1], Init::Zeros, true)
            .unwrap();
        let err = load_checkpoint(&path, &bigger).unwrap_err().to_string();
        assert!(err.contains("b.weight") && err.contains("missing"), "{err}");

        let mut smaller = ParamStore::new(&Device::Cpu);
        smaller
            .builder(0)
            .get("a.weight", &[3, 2], Init::Zeros, true)
            .unwrap();
        let err = load_checkpoint(&path, &smaller).unwrap_err().to_string();
        assert!(
            err.contains("a.bias") && err.contains("unexpected"),
            "{err}"
        );
        // The failed load left the model untouched.
        assert!(smaller.to_host().unwrap()[0].2.iter().all(|&v| v == 0.0));

        // Truncated file: the hash check catches it; the bare loader reports the parse error.
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 5]).unwrap();
        let err = load_checkpoint(&path, &store(0, 3))
            .unwrap_err()
            .to_string();
        assert!(err.contains("SHA-256"), "{err}");
        let err = load_weights(&path, &store(0, 3)).unwrap_err().to_string();
        assert!(err.contains("safetensors"), "{err}");
        std::fs::write(&path, b"garbage").unwrap();
        assert!(load_weights(&path, &store(0, 3)).is_err());
    }
}
