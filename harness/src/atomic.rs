//! Atomic file writes: write to a temporary sibling, fsync, then rename over the target.
//!
//! Every result, table and checkpoint the harness writes goes through here, so an
//! interrupted run never leaves a half-written file where a finished one is expected.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::error::HarnessError;

/// The temporary path used while writing `path`.
pub fn tmp_path(path: &Path) -> PathBuf {
    let mut name = path
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    name.push(format!(".tmp{}", std::process::id()));
    path.with_file_name(name)
}

/// Refuses an output path a rename must not replace (a symlink, directory or device; see
/// `segbench_core::files`); `what` names it in the error.
pub fn check_output(path: &Path, what: &str) -> Result<(), HarnessError> {
    segbench_core::files::check_replaceable(path).map_err(|why| HarnessError::Invalid {
        what: what.into(),
        value: format!("{} ({why})", path.display()),
        accepted: "a path that does not exist yet or is a regular file".into(),
    })
}

/// Writes `bytes` to `path` atomically, creating parent directories.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), HarnessError> {
    let io = |source| HarnessError::Io {
        path: path.display().to_string(),
        source,
    };
    if let Some(parent) = path.parent() {
        if !parent.as_os_str().is_empty() {
            fs::create_dir_all(parent).map_err(io)?;
        }
    }
    check_output(path, "output path")?;
    let tmp = tmp_path(path);
    {
        let mut f = fs::File::create(&tmp).map_err(io)?;
        f.write_all(bytes).map_err(io)?;
        f.sync_all().map_err(io)?;
    }
    fs::rename(&tmp, path).map_err(io)
}

/// Serialises `value` as pretty JSON and writes it atomically.
pub fn write_json_atomic<T: serde::Serialize>(path: &Path, value: &T) -> Result<(), HarnessError> {
    let s = serde_json::to_string_pretty(value).map_err(|e| HarnessError::Format {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    write_atomic(path, s.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_and_leaves_no_temp() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a/b/out.json");
        write_json_atomic(&p, &serde_json::json!({"x": 1})).unwrap();
        assert!(fs::read_to_string(&p).unwrap().contains("\"x\": 1"));
        let leftovers: Vec<_> = fs::read_dir(p.parent().unwrap())
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().contains(".tmp"))
            .collect();
        assert!(leftovers.is_empty());
    }
}
