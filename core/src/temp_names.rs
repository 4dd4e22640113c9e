//! Temporary names private to one process on one host, and the removal of those a killed
//! process left behind.
//!
//! A writer that is killed (`kill -9`, the OOM killer, a node lost under Slurm) cannot remove
//! its temporary file, so the next writer of the same path does: a temporary name carries
//! the writer's host and PID (`<name>.<tag>-<host>-<pid>`), and a name of this host whose
//! process no longer exists is removed. The host part matters on shared filesystems, where
//! a sweep shard on another node may be writing the same path under its own PID; those are
//! never touched. A PID reused by an unrelated process only delays the removal.

use std::path::{Path, PathBuf};

/// This host's name as it appears in temporary names: the kernel's hostname with anything
/// but ASCII letters, digits, `.` and `_` replaced by `_` (no `-`, which separates the PID).
pub fn host_tag() -> String {
    let raw = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_default();
    let tag: String = raw
        .trim()
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '.' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    if tag.is_empty() {
        "host".into()
    } else {
        tag
    }
}

/// `<dir>/<name>.<tag>-<host>-<pid>` for `path` and this process.
pub fn private_temp(path: &Path, tag: &str) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(format!(".{tag}-{}-{}", host_tag(), std::process::id()));
    path.with_file_name(name)
}

/// Whether process `pid` of this host is gone (kill with signal 0 reports ESRCH).
pub fn process_gone(pid: u32) -> bool {
    let Ok(pid) = i32::try_from(pid) else {
        return false;
    };
    if pid <= 0 {
        return false;
    }
    // /proc/<pid> exists exactly while the process (or its zombie) does; no unsafe needed.
    !Path::new("/proc").join(pid.to_string()).exists() && Path::new("/proc/self").exists()
}

/// Removes the temporary files and directories of `path` with `tag` whose writer was a
/// process of this host that is gone, including files a writer derived from its own
/// temporary name (`<name>.<tag>-<host>-<pid>.tmp-...`). Best effort; returns what it removed.
pub fn remove_dead_temps(path: &Path, tag: &str) -> Vec<PathBuf> {
    let Some(name) = path.file_name().map(|n| n.to_string_lossy().into_owned()) else {
        return Vec::new();
    };
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let prefix = format!("{name}.{tag}-{}-", host_tag());
    let mut removed = Vec::new();
    let Ok(entries) = std::fs::read_dir(dir) else {
        return removed;
    };
    for entry in entries.flatten() {
        let file = entry.file_name().to_string_lossy().into_owned();
        let Some(rest) = file.strip_prefix(&prefix) else {
            continue;
        };
        let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
        let tail_ok = rest[digits.len()..].is_empty() || rest[digits.len()..].starts_with('.');
        if !tail_ok || !digits.parse::<u32>().is_ok_and(process_gone) {
            continue;
        }
        let p = entry.path();
        let gone = if p.is_dir() {
            std::fs::remove_dir_all(&p)
        } else {
            std::fs::remove_file(&p)
        };
        if gone.is_ok() {
            removed.push(p);
        }
    }
    removed
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_dead_writers_of_this_host_lose_their_temporaries() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("demos.hdf5");
        let host = host_tag();
        assert!(!host.contains('-') && !host.is_empty());
        let mine = private_temp(&path, "tmp");
        assert_eq!(
            mine.file_name().unwrap().to_string_lossy(),
            format!("demos.hdf5.tmp-{host}-{}", std::process::id())
        );
        // A PID far above Linux's pid_max: no such process.
        let dead = i32::MAX;
        let names = [
            format!("demos.hdf5.tmp-{host}-{dead}"),
            format!("demos.hdf5.tmp-{host}-{dead}.tmp-{host}-{dead}"),
            format!("demos.hdf5.tmp-{host}-{}", std::process::id()),
            format!("demos.hdf5.tmp-otherhost-{dead}"),
            format!("demos.hdf5.part-{host}-{dead}"),
            format!("demos.hdf5.tmp-{host}-{dead}x"),
            "demos.hdf5".to_string(),
        ];
        for n in &names {
            std::fs::write(dir.path().join(n), "x").unwrap();
        }
        let removed = remove_dead_temps(&path, "tmp");
        assert_eq!(removed.len(), 2, "{removed:?}");
        for (i, n) in names.iter().enumerate() {
            assert_eq!(dir.path().join(n).exists(), i >= 2, "{n}");
        }
        assert!(!process_gone(std::process::id()));
        assert!(process_gone(dead as u32));
    }
}
