//! What a result file records about where it was made: the output of a small command (git,
//! rustc, date), the CPU model, and the commit of the working tree. Shared by the regression
//! reference header (`regress`) and the benchmark report (`bench`).

use std::process::{Command, Stdio};

/// Trimmed stdout of `prog args` when it runs and succeeds with non-empty output.
pub fn command_output(prog: &str, args: &[&str]) -> Option<String> {
    let out = Command::new(prog)
        .args(args)
        .stderr(Stdio::null())
        .output()
        .ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
        .filter(|s| !s.is_empty())
}

/// This machine's host name, if the system reports one.
pub fn hostname() -> Option<String> {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .or_else(|_| std::fs::read_to_string("/etc/hostname"))
        .ok()
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
}

/// The CPU model from /proc/cpuinfo (`model name`), if the system reports one.
pub fn cpu_model() -> Option<String> {
    std::fs::read_to_string("/proc/cpuinfo").ok().and_then(|s| {
        s.lines()
            .find(|l| l.starts_with("model name"))
            .and_then(|l| l.split_once(':'))
            .map(|(_, v)| v.trim().to_string())
    })
}

/// The working tree's commit, noting uncommitted changes to tracked files.
pub fn git_commit() -> String {
    match command_output("git", &["rev-parse", "HEAD"]) {
        Some(sha) => {
            let dirty =
                command_output("git", &["status", "--porcelain", "--untracked-files=no"]).is_some();
            if dirty {
                format!("{sha} (plus uncommitted changes)")
            } else {
                sha
            }
        }
        None => "unknown (not a git checkout)".into(),
    }
}
