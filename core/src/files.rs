//! The one rule every writer of a result applies before it renames a finished temporary
//! file over its target: the target must not exist or be a regular file. A rename replaces
//! a symlink (not the file it points to), a device or a FIFO with a regular file, so `--out
//! /dev/null` run as root would have replaced the system's null device; writers refuse such
//! targets instead, before any compute where they can. [`write_atomic`] is the one
//! temp-file-and-rename writer built on it.

use std::io::Write;
use std::path::Path;

use crate::temp_names::{private_temp, remove_dead_temps};

/// Writes `bytes` to `path` so a reader sees the old content or the new, whole: a temporary
/// file beside it private to this process (`<name>.tmp-<host>-<pid>`), fsync, rename, then
/// the directory synced. Temporaries of killed writers of `path` are removed first; this
/// writer's own is removed on any failure (a full disk, a failed rename), so nothing is left
/// behind. The caller has checked `path` with [`check_replaceable`].
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    remove_dead_temps(path, "tmp");
    let tmp = private_temp(path, "tmp");
    let written = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
        return written;
    }
    // Persist the rename itself; not every filesystem can sync a directory.
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// Ok when `path` does not exist or is a regular file (a symlink is not followed); else a
/// sentence saying what it is, for the caller's error.
pub fn check_replaceable(path: &Path) -> Result<(), String> {
    let meta = match std::fs::symlink_metadata(path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(format!("cannot inspect it: {e}")),
        Ok(m) => m,
    };
    let ft = meta.file_type();
    if ft.is_file() {
        return Ok(());
    }
    let kind = if ft.is_symlink() {
        "a symbolic link"
    } else if ft.is_dir() {
        "a directory"
    } else {
        "a special file (device, FIFO or socket)"
    };
    Err(format!(
        "refusing to replace it: it is {kind}, not a regular file (write to a new path)"
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_missing_paths_and_regular_files_are_replaceable() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("f");
        assert!(check_replaceable(&file).is_ok());
        std::fs::write(&file, "x").unwrap();
        assert!(check_replaceable(&file).is_ok());
        let link = dir.path().join("l");
        std::os::unix::fs::symlink(&file, &link).unwrap();
        assert!(check_replaceable(&link)
            .unwrap_err()
            .contains("symbolic link"));
        assert!(check_replaceable(dir.path())
            .unwrap_err()
            .contains("directory"));
        assert!(check_replaceable(Path::new("/dev/null"))
            .unwrap_err()
            .contains("special file"));
    }
}
