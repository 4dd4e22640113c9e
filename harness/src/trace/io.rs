//! Reading and writing trace files (`traces/episode_NNNN.json.gz`): gzip'd JSON written
//! through the harness's atomic writer, read back with the schema and version checked
//! before the steps are trusted.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use flate2::read::GzDecoder;
use flate2::write::GzEncoder;
use flate2::Compression;

use super::{EpisodeTrace, TRACE_SCHEMA, TRACE_VERSION};
use crate::atomic::write_atomic;
use crate::error::HarnessError;

/// Directory of an evaluation's traces, beside its `eval_info.json`.
pub const TRACE_DIR: &str = "traces";

/// Largest decompressed trace read back (a damaged or hostile file must not exhaust memory).
const MAX_TRACE_BYTES: u64 = 1 << 30;

/// Path of episode `episode`'s trace under the evaluation directory `eval_dir`.
pub fn trace_path(eval_dir: &Path, episode: usize) -> PathBuf {
    eval_dir
        .join(TRACE_DIR)
        .join(format!("episode_{episode:04}.json.gz"))
}

fn format_err(path: &Path, message: impl ToString) -> HarnessError {
    HarnessError::Format {
        path: path.display().to_string(),
        message: message.to_string(),
    }
}

/// Writes `trace` to `path` (atomically; parent directories are created).
pub fn write_trace(path: &Path, trace: &EpisodeTrace) -> Result<(), HarnessError> {
    let json = serde_json::to_vec(trace).map_err(|e| format_err(path, e))?;
    let mut gz = GzEncoder::new(Vec::with_capacity(json.len() / 4), Compression::default());
    gz.write_all(&json)
        .and_then(|_| gz.finish())
        .map_err(|e| format_err(path, e))
        .and_then(|bytes| write_atomic(path, &bytes))
}

/// Reads a trace file, checking its schema and version.
pub fn read_trace(path: &Path) -> Result<EpisodeTrace, HarnessError> {
    let f = std::fs::File::open(path).map_err(|source| HarnessError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let mut json = Vec::new();
    GzDecoder::new(f)
        .take(MAX_TRACE_BYTES + 1)
        .read_to_end(&mut json)
        .map_err(|e| format_err(path, format!("not a gzip'd trace: {e}")))?;
    if json.len() as u64 > MAX_TRACE_BYTES {
        return Err(format_err(
            path,
            format!("decompresses to more than {MAX_TRACE_BYTES} bytes"),
        ));
    }
    // Schema and version first, so a file of another kind or a newer layout gets a message
    // naming what it is rather than a missing-field error.
    let head: serde_json::Value = serde_json::from_slice(&json).map_err(|e| format_err(path, e))?;
    let schema = head.get("schema").and_then(|v| v.as_str()).unwrap_or("");
    let version = head.get("version").and_then(|v| v.as_u64());
    if schema != TRACE_SCHEMA || version != Some(u64::from(TRACE_VERSION)) {
        return Err(format_err(
            path,
            format!(
                "schema `{schema}` version {version:?}; this segbench reads `{TRACE_SCHEMA}` version {TRACE_VERSION}"
            ),
        ));
    }
    serde_json::from_value(head).map_err(|e| format_err(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trace::TraceStep;
    use segbench_core::{Action, ObsLayout, PlannedTrajectory};

    fn sample() -> EpisodeTrace {
        let a = Action::new([0.1, 0.2, 0.3], [0.0, 0.0, 0.0, 1.0], 1.0);
        EpisodeTrace {
            schema: TRACE_SCHEMA.into(),
            version: TRACE_VERSION,
            task: "reach_target-v0".into(),
            policy: "segdiff".into(),
            checkpoint: "m/model.safetensors".into(),
            overrides: Default::default(),
            layout: ObsLayout::from_sizes(&[("eef_pos", 3), ("gripper", 1)]),
            episode: 0,
            seed: 100_000,
            success: true,
            steps: vec![TraceStep {
                t: 0,
                obs: vec![0.1, 0.2, 0.3, 1.0],
                action: a,
                reward: 0.5,
                branch: Some("rand".into()),
                values: [("d_valid".to_string(), 0.25)].into_iter().collect(),
                plans: vec![PlannedTrajectory {
                    name: "executed".into(),
                    actions: vec![a, a],
                }],
                target: Some(a),
                latency_ms: 1.5,
            }],
        }
    }

    #[test]
    fn round_trips_and_checks_the_schema() {
        let dir = tempfile::tempdir().unwrap();
        let p = trace_path(dir.path(), 3);
        assert!(p.ends_with("traces/episode_0003.json.gz"));
        let t = sample();
        write_trace(&p, &t).unwrap();
        assert_eq!(read_trace(&p).unwrap(), t);
        assert_eq!(t.eef_path().unwrap(), vec![[0.1, 0.2, 0.3]]);
        assert_eq!(t.gripper().unwrap(), vec![1.0]);

        // A newer version is refused with both versions named.
        let mut newer = serde_json::to_value(&t).unwrap();
        newer["version"] = serde_json::json!(TRACE_VERSION + 1);
        let q = dir.path().join("newer.json.gz");
        let mut gz = GzEncoder::new(Vec::new(), Compression::default());
        gz.write_all(newer.to_string().as_bytes()).unwrap();
        std::fs::write(&q, gz.finish().unwrap()).unwrap();
        let e = read_trace(&q).unwrap_err().to_string();
        assert!(
            e.contains("version Some(2)") && e.contains("version 1"),
            "{e}"
        );

        // Not gzip at all.
        let r = dir.path().join("plain.json.gz");
        std::fs::write(&r, b"{}").unwrap();
        let e = read_trace(&r).unwrap_err().to_string();
        assert!(e.contains("not a gzip'd trace"), "{e}");
    }
}
