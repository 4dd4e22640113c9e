//! Atomic file writes: write to a temporary sibling, fsync, then rename over the target.
//!
//! Every result, table and checkpoint the harness writes goes through here, so an
//! interrupted run never leaves a half-written file where a finished one is expected.

use std::fs;
use std::path::Path;

use crate::error::HarnessError;

/// Refuses an output path a rename must not replace (a symlink, directory or device; see
/// `segbench_core::files`); `what` names it in the error.
pub fn check_output(path: &Path, what: &str) -> Result<(), HarnessError> {
    segbench_core::files::check_replaceable(path).map_err(|why| HarnessError::Invalid {
        what: what.into(),
        value: format!("{} ({why})", path.display()),
        accepted: "a path that does not exist yet or is a regular file".into(),
    })
}

/// Whether `a` and `b` name the same existing file (same device and inode, so hard links
/// and `./x` vs `x` count).
fn same_file(a: &Path, b: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (fs::metadata(a), fs::metadata(b)) {
        (Ok(x), Ok(y)) => x.dev() == y.dev() && x.ino() == y.ino(),
        _ => false,
    }
}

/// Refuses an output `path` (given by `flag`) that is one of the command's `inputs` (flag,
/// path), whatever `--force` says, and an existing one unless `force`; checked before any
/// compute, so nothing the user had is replaced by accident.
pub fn check_new_output(
    path: &Path,
    flag: &str,
    inputs: &[(&str, &Path)],
    force: bool,
) -> Result<(), HarnessError> {
    if let Some((input, _)) = inputs.iter().find(|(_, p)| same_file(path, p)) {
        return Err(HarnessError::Invalid {
            what: flag.into(),
            value: format!("{} (it is the command's input {input})", path.display()),
            accepted: format!("a path other than the {input} file"),
        });
    }
    check_output(path, flag)?;
    check_writable(path, flag)?;
    if !force && fs::symlink_metadata(path).is_ok() {
        return Err(HarnessError::Invalid {
            what: flag.into(),
            value: format!("{} (it exists)", path.display()),
            accepted: "a path that does not exist yet, or --force to replace it".into(),
        });
    }
    Ok(())
}

/// Checks, before any compute, that a file can be created beside `path`: in its directory,
/// or, when that does not exist yet, in the nearest ancestor that does (the writer creates
/// the rest). Probes with a private temporary file that is removed at once; an error names
/// `flag`, the path and the reason (read-only filesystem, no such directory, permissions).
pub fn check_writable(path: &Path, flag: &str) -> Result<(), HarnessError> {
    let mut dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => Path::new(".").to_path_buf(),
    };
    while fs::symlink_metadata(&dir).is_err() {
        match dir.parent() {
            Some(p) if !p.as_os_str().is_empty() => dir = p.to_path_buf(),
            _ => {
                dir = Path::new(".").to_path_buf();
                break;
            }
        }
    }
    let probe = segbench_core::temp_names::private_temp(&dir.join(".segbench-probe"), "tmp");
    match fs::File::create(&probe) {
        Ok(_) => {
            let _ = fs::remove_file(&probe);
            Ok(())
        }
        Err(e) => Err(HarnessError::Invalid {
            what: flag.into(),
            value: format!(
                "{} (cannot create a file in {}: {e})",
                path.display(),
                dir.display()
            ),
            accepted: "a path in a writable directory".into(),
        }),
    }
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
    segbench_core::files::write_atomic(path, bytes).map_err(io)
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
    fn inputs_are_never_outputs_and_existing_outputs_need_force() {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("demos.hdf5");
        fs::write(&input, "data").unwrap();
        let via_dot = dir.path().join(".").join("demos.hdf5");
        for force in [false, true] {
            let e = check_new_output(&via_dot, "--out", &[("--demos", &input)], force)
                .unwrap_err()
                .to_string();
            assert!(e.contains("input --demos"), "{e}");
        }
        let out = dir.path().join("eval_info.json");
        check_new_output(&out, "--out", &[("--demos", &input)], false).unwrap();
        fs::write(&out, "{}").unwrap();
        let e = check_new_output(&out, "--out", &[], false)
            .unwrap_err()
            .to_string();
        assert!(e.contains("exists") && e.contains("--force"), "{e}");
        check_new_output(&out, "--out", &[], true).unwrap();
        // Writability is checked before any compute, through missing parents too.
        check_writable(&dir.path().join("a/b/c.json"), "--out").unwrap();
        let e = check_writable(Path::new("/proc/no/such.json"), "--out")
            .unwrap_err()
            .to_string();
        assert!(e.contains("--out") && e.contains("cannot create"), "{e}");
        assert!(!dir.path().join("a").exists());
        assert_eq!(fs::read_to_string(&out).unwrap(), "{}");
    }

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
