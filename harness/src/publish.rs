//! Publishing a training directory whole: a reader of `--out` sees the previous checkpoint or
//! the new one, never a mix, whenever the writer is killed.
//!
//! A checkpoint is several files (weights, sidecar, `train_info.json`, caches), and no
//! sequence of per-file renames makes several files change at once: a kill between the
//! weights' and the sidecar's renames used to leave the new weights beside the old sidecar,
//! which destroyed the previous model. `train` therefore writes everything into a staging
//! directory beside `--out` (`.<name>.staging-<pid>`, same filesystem) and publishes it with
//! one atomic step: a plain rename when `--out` does not exist, else Linux's
//! `renameat2(RENAME_EXCHANGE)`, which swaps the two directories in one operation; the old
//! one (now under the staging name) is then removed. Where the filesystem cannot exchange
//! (NFS, non-Linux), the fallback is two renames through `.<name>.old-<pid>`: a kill between
//! them leaves no `--out`, never a mixed one, and the next `train` into that path restores
//! the old directory before it starts. Leftovers of killed writers (their PID is gone) are
//! removed by the next writer of the same path.

use std::ffi::OsString;
use std::fs;
use std::path::{Path, PathBuf};

use segbench_core::temp_names::process_gone;

use crate::error::{io_err, HarnessError};
use crate::results::{RECON_CSV, TRAIN_INFO, TRAIN_MARKER, WEIGHTS};

/// The entries a training directory may hold: the checkpoint (weights, sidecar, SegDiff's
/// reconstruction cache), `train_info.json`, and a sweep's marker and reconstruction CSV.
/// Publishing replaces the whole directory, so `train` refuses an `--out` holding anything
/// else (it would be lost).
pub const CHECKPOINT_ENTRIES: [&str; 6] = [
    WEIGHTS,
    "model.json",
    "model.recon.json",
    TRAIN_INFO,
    TRAIN_MARKER,
    RECON_CSV,
];

/// Whether `name` is a checkpoint entry or a temporary file of one (`.model.json.tmp-12`,
/// `train_info.json.tmp34`: what a writer killed mid-write leaves).
fn is_checkpoint_entry(name: &str) -> bool {
    let bare = name.strip_prefix('.').unwrap_or(name);
    CHECKPOINT_ENTRIES
        .iter()
        .any(|e| bare == *e || bare.starts_with(&format!("{e}.tmp")))
}

/// Checks, before any compute, that `out` can be published over: it does not exist, or it is
/// a directory (not a symlink) holding only [`CHECKPOINT_ENTRIES`].
pub fn check_checkpoint_dir(out: &Path) -> Result<(), HarnessError> {
    let invalid = |why: String| HarnessError::Invalid {
        what: "training output directory".into(),
        value: format!("{} ({why})", out.display()),
        accepted: format!(
            "a new directory, or one holding only a checkpoint ({})",
            CHECKPOINT_ENTRIES.join(", ")
        ),
    };
    let meta = match fs::symlink_metadata(out) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(io_err(out)(e)),
        Ok(m) => m,
    };
    if meta.file_type().is_symlink() {
        return Err(invalid("it is a symbolic link".into()));
    }
    if !meta.is_dir() {
        return Err(invalid("it is not a directory".into()));
    }
    let mut foreign = Vec::new();
    for entry in fs::read_dir(out).map_err(io_err(out))? {
        let name = entry.map_err(io_err(out))?.file_name();
        let name = name.to_string_lossy();
        if !is_checkpoint_entry(&name) {
            foreign.push(name.into_owned());
        }
    }
    if !foreign.is_empty() {
        foreign.sort();
        return Err(invalid(format!(
            "it holds {}, which publishing the new checkpoint would delete",
            foreign.join(", ")
        )));
    }
    Ok(())
}

/// A staging directory for one write of `out`; removed on drop unless published.
#[derive(Debug)]
pub struct Staging {
    dir: PathBuf,
    out: PathBuf,
    published: bool,
}

/// `<parent>/.<name>.<what>-<pid>` for `out`.
fn sibling(out: &Path, what: &str, pid: u32) -> PathBuf {
    let mut name = OsString::from(".");
    name.push(out.file_name().unwrap_or_default());
    name.push(format!(".{what}-{pid}"));
    out.with_file_name(name)
}

/// The leftovers of killed writers of `out`: `(kind, path)` for every sibling named
/// `.<name>.staging-<pid>` or `.<name>.old-<pid>` whose process is gone.
fn dead_leftovers(out: &Path) -> Result<Vec<(String, PathBuf)>, HarnessError> {
    let parent = out.parent().unwrap_or(Path::new("."));
    let parent = if parent.as_os_str().is_empty() {
        Path::new(".")
    } else {
        parent
    };
    let Some(name) = out.file_name().map(|n| n.to_string_lossy().into_owned()) else {
        return Ok(Vec::new());
    };
    let prefix = format!(".{name}.");
    let mut found = Vec::new();
    let Ok(entries) = fs::read_dir(parent) else {
        return Ok(found);
    };
    for entry in entries {
        let entry = entry.map_err(io_err(parent))?;
        let file = entry.file_name().to_string_lossy().into_owned();
        let Some(rest) = file.strip_prefix(&prefix) else {
            continue;
        };
        let Some((kind, pid)) = rest.split_once('-') else {
            continue;
        };
        if !matches!(kind, "staging" | "old") {
            continue;
        }
        if pid.parse::<u32>().is_ok_and(process_gone) {
            found.push((kind.to_string(), entry.path()));
        }
    }
    Ok(found)
}

impl Staging {
    /// Creates the staging directory of `out` (and `out`'s parents). Before that, repairs
    /// what killed writers of `out` left: an `out` missing between the fallback's two
    /// renames gets its old directory back, and dead staging / old directories are removed.
    pub fn create(out: &Path) -> Result<Self, HarnessError> {
        if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
            fs::create_dir_all(parent).map_err(io_err(parent))?;
        }
        for (kind, path) in dead_leftovers(out)? {
            if kind == "old" && fs::symlink_metadata(out).is_err() {
                fs::rename(&path, out).map_err(io_err(out))?;
            } else {
                fs::remove_dir_all(&path).map_err(io_err(&path))?;
            }
        }
        let dir = sibling(out, "staging", std::process::id());
        if dir.exists() {
            fs::remove_dir_all(&dir).map_err(io_err(&dir))?;
        }
        fs::create_dir(&dir).map_err(io_err(&dir))?;
        Ok(Self {
            dir,
            out: out.to_path_buf(),
            published: false,
        })
    }

    /// The directory to write the new checkpoint into.
    pub fn path(&self) -> &Path {
        &self.dir
    }

    /// Replaces `out` with the staging directory in one atomic step (see the module docs),
    /// then removes the previous directory.
    pub fn publish(mut self) -> Result<(), HarnessError> {
        sync_dir(&self.dir);
        let parent = self.out.parent().map(Path::to_path_buf);
        match fs::symlink_metadata(&self.out) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                fs::rename(&self.dir, &self.out).map_err(io_err(&self.out))?;
            }
            Err(e) => return Err(io_err(&self.out)(e)),
            Ok(_) => match exchange(&self.dir, &self.out) {
                Ok(()) => {
                    // `self.dir` now holds the previous checkpoint.
                    fs::remove_dir_all(&self.dir).map_err(io_err(&self.dir))?;
                }
                Err(e) if exchange_unsupported(&e) => {
                    let old = sibling(&self.out, "old", std::process::id());
                    fs::rename(&self.out, &old).map_err(io_err(&self.out))?;
                    fs::rename(&self.dir, &self.out).map_err(io_err(&self.out))?;
                    fs::remove_dir_all(&old).map_err(io_err(&old))?;
                }
                Err(e) => return Err(io_err(&self.out)(e)),
            },
        }
        self.published = true;
        if let Some(p) = parent {
            sync_dir(if p.as_os_str().is_empty() {
                Path::new(".")
            } else {
                &p
            });
        }
        Ok(())
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.published {
            let _ = fs::remove_dir_all(&self.dir);
        }
    }
}

/// Persists a directory's entries; not every filesystem can sync a directory.
fn sync_dir(dir: &Path) {
    if let Ok(d) = fs::File::open(dir) {
        let _ = d.sync_all();
    }
}

/// Whether an exchange failed because the system or filesystem lacks it.
fn exchange_unsupported(e: &std::io::Error) -> bool {
    matches!(
        e.raw_os_error(),
        Some(libc::EINVAL) | Some(libc::ENOSYS) | Some(libc::EOPNOTSUPP)
    )
}

/// Swaps two paths atomically (`renameat2(RENAME_EXCHANGE)`).
#[cfg(target_os = "linux")]
fn exchange(a: &Path, b: &Path) -> std::io::Result<()> {
    use std::os::unix::ffi::OsStrExt;
    let c = |p: &Path| {
        std::ffi::CString::new(p.as_os_str().as_bytes())
            .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e))
    };
    let (a, b) = (c(a)?, c(b)?);
    // SAFETY: both paths are valid NUL-terminated strings that outlive the call; the raw
    // syscall is used because older C libraries lack a renameat2 wrapper.
    let rc = unsafe {
        libc::syscall(
            libc::SYS_renameat2,
            libc::AT_FDCWD,
            a.as_ptr(),
            libc::AT_FDCWD,
            b.as_ptr(),
            libc::RENAME_EXCHANGE,
        )
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// No atomic exchange off Linux: the caller falls back to two renames.
#[cfg(not(target_os = "linux"))]
fn exchange(_a: &Path, _b: &Path) -> std::io::Result<()> {
    Err(std::io::Error::from_raw_os_error(libc::ENOSYS))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) {
        fs::create_dir_all(dir).unwrap();
        fs::write(dir.join(name), text).unwrap();
    }

    #[test]
    fn publishing_replaces_the_whole_directory() {
        let root = tempfile::tempdir().unwrap();
        let out = root.path().join("ck");
        for (round, text) in ["first", "second"].iter().enumerate() {
            let s = Staging::create(&out).unwrap();
            write(s.path(), WEIGHTS, text);
            if round == 0 {
                write(s.path(), "model.recon.json", "cache of the first");
            }
            s.publish().unwrap();
            assert_eq!(fs::read_to_string(out.join(WEIGHTS)).unwrap(), *text);
        }
        // The first model's cache went with it; nothing is left beside `out`.
        assert!(!out.join("model.recon.json").exists());
        assert_eq!(fs::read_dir(root.path()).unwrap().count(), 1);
    }

    #[test]
    fn an_unpublished_staging_leaves_the_old_directory() {
        let root = tempfile::tempdir().unwrap();
        let out = root.path().join("ck");
        write(&out, WEIGHTS, "old");
        {
            let s = Staging::create(&out).unwrap();
            write(s.path(), WEIGHTS, "new, abandoned");
        }
        assert_eq!(fs::read_to_string(out.join(WEIGHTS)).unwrap(), "old");
        assert_eq!(fs::read_dir(root.path()).unwrap().count(), 1);
    }

    #[test]
    fn dead_writers_leftovers_are_repaired() {
        let root = tempfile::tempdir().unwrap();
        let out = root.path().join("ck");
        // A PID far above Linux's pid_max: no such process.
        let dead = i32::MAX as u32;
        write(&sibling(&out, "staging", dead), WEIGHTS, "half");
        // Killed between the fallback's renames: `out` is missing, its old copy beside it.
        write(&sibling(&out, "old", dead), WEIGHTS, "old");
        let s = Staging::create(&out).unwrap();
        assert_eq!(fs::read_to_string(out.join(WEIGHTS)).unwrap(), "old");
        assert!(!sibling(&out, "staging", dead).exists());
        drop(s);
        assert_eq!(fs::read_dir(root.path()).unwrap().count(), 1);
    }

    #[test]
    fn foreign_entries_and_non_directories_are_refused() {
        let root = tempfile::tempdir().unwrap();
        let out = root.path().join("ck");
        check_checkpoint_dir(&out).unwrap();
        write(&out, WEIGHTS, "w");
        write(&out, ".model.json.tmp-77", "t");
        check_checkpoint_dir(&out).unwrap();
        write(&out, "demos.hdf5", "data");
        let e = check_checkpoint_dir(&out).unwrap_err().to_string();
        assert!(
            e.contains("demos.hdf5") && e.contains("model.safetensors"),
            "{e}"
        );
        let file = root.path().join("file");
        fs::write(&file, "x").unwrap();
        let e = check_checkpoint_dir(&file).unwrap_err().to_string();
        assert!(e.contains("not a directory"), "{e}");
        let link = root.path().join("link");
        std::os::unix::fs::symlink(&out, &link).unwrap();
        let e = check_checkpoint_dir(&link).unwrap_err().to_string();
        assert!(e.contains("symbolic link"), "{e}");
    }
}
