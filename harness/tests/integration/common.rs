//! Helpers shared by the harness's integration tests: toy sweeps small enough to train and
//! evaluate in seconds, running the `segbench` binary, and finding result files in a sweep's
//! output tree. Not every helper is used in every feature set (main.rs allows `dead_code`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// SegDiff train settings at toy scale: an MLP noise net of width 32 (set explicitly: the
/// quick profile is a transformer), 3 DDIM sampling / inversion steps, 16 reconstruction
/// samples for the threshold, a 5-step warmup.
pub fn segdiff_toy_sets(train_steps: u32) -> String {
    format!(
        r#"{{ train_steps = {train_steps}, net = {{ kind = "mlp", hidden = [32] }}, "recon.max_samples" = 16, "inference.sampling_steps" = 3, "inference.inversion_steps" = 3, "train.optim.lr_warmup_steps" = 5 }}"#
    )
}

/// DP train settings at toy scale: the same MLP, horizon 8 with 4 executed actions, 3 DDIM steps.
pub fn dp_toy_sets(train_steps: u32) -> String {
    format!(
        r#"{{ train_steps = {train_steps}, net = {{ kind = "mlp", hidden = [32] }}, horizon = 8, "inference.n_action_steps" = 4, "inference.sampling_steps" = 3, "train.optim.lr_warmup_steps" = 5 }}"#
    )
}

/// A toy sweep on reach_target with 3 demos: `episodes` evaluation episodes (all in one batch),
/// SegDiff and DP defaults from [`segdiff_toy_sets`] / [`dp_toy_sets`], then `variants`
/// (`[[variant]]` tables) verbatim.
pub fn toy_sweep(
    name: &str,
    seeds: &str,
    episodes: u32,
    train_steps: u32,
    variants: &str,
) -> String {
    format!(
        r#"
name = "{name}"
tasks = ["reach_target"]
demos = [3]
seeds = {seeds}

[eval]
episodes = {episodes}
n_envs = {episodes}

[defaults.segdiff]
train_sets = {segdiff}

[defaults.dp]
train_sets = {dp}
{variants}"#,
        segdiff = segdiff_toy_sets(train_steps),
        dp = dp_toy_sets(train_steps),
    )
}

/// `segbench collect` of `n` reach_target demos into `path` (asserting success).
pub fn collect_reach(path: &Path, n: &str) {
    let o = segbench(&[
        "collect",
        "--task",
        "reach_target",
        "--episodes",
        n,
        "--out",
        path.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
}

/// Runs the `segbench` binary built for these tests.
pub fn segbench(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_segbench"))
        .args(args)
        .output()
        .unwrap()
}

/// Runs the `segbench` binary with one resource limit (`RLIMIT_AS` for bounded memory,
/// `RLIMIT_FSIZE` for a full disk) set to `max` bytes; SIGXFSZ is ignored, so a write past a
/// file-size limit fails with EFBIG as on a full disk instead of killing the process.
pub fn segbench_limited(args: &[&str], resource: libc::__rlimit_resource_t, max: u64) -> Output {
    use std::os::unix::process::CommandExt;
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_segbench"));
    cmd.args(args);
    // SAFETY: between fork and exec only async-signal-safe calls (signal, setrlimit).
    unsafe {
        cmd.pre_exec(move || {
            libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
            let lim = libc::rlimit {
                rlim_cur: max,
                rlim_max: max,
            };
            if libc::setrlimit(resource, &lim) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    cmd.output().unwrap()
}

/// A finished process's stdout and stderr, for assertions and failure messages.
pub fn text(o: &Output) -> String {
    format!(
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// Every file called `name` under `root` (recursively), sorted; none if `root` is missing.
pub fn files_named(root: &Path, name: &str) -> Vec<PathBuf> {
    fn walk(d: &Path, name: &str, out: &mut Vec<PathBuf>) {
        let Ok(rd) = std::fs::read_dir(d) else { return };
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(&p, name, out);
            } else if p.file_name().and_then(|n| n.to_str()) == Some(name) {
                out.push(p);
            }
        }
    }
    let mut out = Vec::new();
    walk(root, name, &mut out);
    out.sort();
    out
}

/// Fields that legitimately differ between runs: wall-clock timings (`*_s`, `*_ms`, counters
/// such as `sum.sampling_ms`) and the absolute checkpoint path.
fn is_run_specific(key: &str) -> bool {
    key == "checkpoint" || key.ends_with("_s") || key.ends_with("_ms")
}

fn strip_run_specific(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Object(m) => {
            m.retain(|k, _| !is_run_specific(k));
            m.values_mut().for_each(strip_run_specific);
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(strip_run_specific),
        _ => {}
    }
}

/// Every file named `name` under `root`, by path relative to `root`, after `f`.
pub fn contents<T>(root: &Path, name: &str, f: impl Fn(&Path) -> T) -> BTreeMap<PathBuf, T> {
    files_named(root, name)
        .into_iter()
        .map(|p| (p.strip_prefix(root).unwrap().to_path_buf(), f(&p)))
        .collect()
}

/// Every `eval_info.json` under `root`, without its run-specific fields.
pub fn eval_results(root: &Path) -> BTreeMap<PathBuf, serde_json::Value> {
    contents(root, "eval_info.json", |p| {
        let mut j: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap();
        strip_run_specific(&mut j);
        j
    })
}
