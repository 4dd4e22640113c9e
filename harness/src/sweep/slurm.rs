//! `segbench sweep CONFIG --out OUT --slurm N`: a sweep as a Slurm array job (one task per
//! shard, `--shard $SLURM_ARRAY_TASK_ID/N`) plus a collate job (table and plots) that runs
//! once the array has ended, whatever its tasks' exit codes.
//!
//! Everything is checked before anything is queued: N against the sweep's training jobs
//! (a shard is a set of trainings with their evaluations, so more shards than trainings
//! would leave some empty), that `sbatch` exists, and that the controller accepts the
//! submission (`sbatch --test-only` with the user's arguments). OUT is made absolute (tasks
//! may start in another directory) and must be on a file system every node sees; OUT under
//! /tmp is accepted with a warning (right for a one-node cluster only). The tasks run the
//! sweep file copied to `OUT/slurm/sweep.toml` at submission, so editing the original later
//! cannot change a running sweep; a narrowed submission (`--seeds 1` ...) passes the same
//! flags to every task. A resubmission of the same command submits only the shards
//! that are not done (nor still running): finished jobs inside a shard are skipped anyway,
//! so a failed or killed task is resumed by running the command again. Each submission is
//! appended to `OUT/slurm/submissions.json`.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde::{Deserialize, Serialize};

use super::graph::load_sweep;
use super::narrow::Narrowing;
use super::shard::Shard;
use super::shard_state::{shard_row, ShardState};
use crate::atomic::{write_atomic, write_json_atomic};
use crate::error::{io_err, HarnessError};
use crate::results::{read_result, write_plan};

/// Directory of the submission files and task logs, under OUT.
pub const SLURM_DIR: &str = "slurm";
/// The submission log, under [`SLURM_DIR`].
pub const SUBMISSIONS: &str = "submissions.json";

/// A Slurm submission request.
#[derive(Debug, Clone)]
pub struct SlurmOptions {
    /// Sweep file.
    pub config: PathBuf,
    /// Output directory (shared by all nodes).
    pub out: PathBuf,
    /// Number of shards (array tasks).
    pub shards: u64,
    /// The sbatch program (a name on PATH or a path).
    pub sbatch: String,
    /// Extra sbatch arguments (partition, time, memory, account, ...), passed to both jobs.
    pub sbatch_args: Vec<String>,
    /// Compute threads per task (also its `--cpus-per-task`).
    pub threads: usize,
    /// The segbench executable the tasks run.
    pub exe: PathBuf,
    /// The command line's narrowing (`--seeds` ...), applied here and passed to every task.
    pub narrowing: Narrowing,
}

/// One submission, as recorded in `submissions.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Submission {
    /// Shard count N.
    pub shards: u64,
    /// The shard indices submitted (all of 0..N the first time; the unfinished ones after).
    pub tasks: Vec<u64>,
    /// Array job id.
    pub array_job: String,
    /// Collate job id.
    pub collate_job: String,
    /// The sweep copy the tasks run.
    pub sweep: String,
    /// The extra sbatch arguments.
    pub sbatch_args: Vec<String>,
    /// UTC time of submission.
    pub submitted: String,
}

/// What [`submit`] did.
#[derive(Debug, Clone)]
pub struct SubmitOutcome {
    /// The submission (None when every shard was already done or running).
    pub submission: Option<Submission>,
    /// Warnings and notes for the user.
    pub notes: Vec<String>,
    /// The absolute output directory.
    pub out: PathBuf,
}

/// Single-quotes `s` for a POSIX shell.
pub fn shell_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// Finds `prog` (a path, or a name on PATH).
fn find_program(prog: &str) -> Option<PathBuf> {
    if prog.contains('/') {
        let p = PathBuf::from(prog);
        return p.is_file().then_some(p);
    }
    std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths)
            .map(|d| d.join(prog))
            .find(|p| p.is_file())
    })
}

fn run_sbatch(sbatch: &Path, args: &[String]) -> Result<String, HarnessError> {
    let out = Command::new(sbatch)
        .args(args)
        .output()
        .map_err(io_err(sbatch))?;
    if !out.status.success() {
        return Err(HarnessError::Invalid {
            what: "sbatch".into(),
            value: format!(
                "`{} {}` failed ({}): {}",
                sbatch.display(),
                args.join(" "),
                out.status,
                String::from_utf8_lossy(&out.stderr).trim()
            ),
            accepted: "a submission the Slurm controller accepts (is the cluster up and \
                       SLURM_CONF right? are the --sbatch-arg values valid there?)"
                .into(),
        });
    }
    // --test-only answers on stderr; --parsable prints `jobid[;cluster]` on stdout.
    Ok(String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn read_submissions(path: &Path) -> Result<Vec<Submission>, HarnessError> {
    if path.is_file() {
        read_result(path)
    } else {
        Ok(Vec::new())
    }
}

/// The submissions recorded under `out` (oldest first).
pub fn submissions(out: &Path) -> Result<Vec<Submission>, HarnessError> {
    read_submissions(&out.join(SLURM_DIR).join(SUBMISSIONS))
}

/// Compresses shard indices into Slurm's array syntax (`0-2,5`).
pub fn array_spec(tasks: &[u64]) -> String {
    let mut parts = Vec::new();
    let mut i = 0;
    while i < tasks.len() {
        let start = tasks[i];
        let mut end = start;
        while i + 1 < tasks.len() && tasks[i + 1] == end + 1 {
            i += 1;
            end = tasks[i];
        }
        parts.push(if start == end {
            start.to_string()
        } else {
            format!("{start}-{end}")
        });
        i += 1;
    }
    parts.join(",")
}

/// The shell command of one array task: the sweep copy's shard `$SLURM_ARRAY_TASK_ID` of
/// `shards`, with the submission's narrowing flags, every argument quoted.
pub fn task_command(
    exe: &Path,
    sweep_copy: &Path,
    out: &Path,
    shards: u64,
    threads: usize,
    narrowing: &Narrowing,
) -> String {
    let q = |p: &Path| shell_quote(&p.display().to_string());
    let narrow: String = narrowing
        .to_args()
        .iter()
        .map(|a| format!(" {}", shell_quote(a)))
        .collect();
    format!(
        "exec {} --threads {threads} sweep {} --out {} --shard \"${{SLURM_ARRAY_TASK_ID}}/{shards}\"{narrow}",
        q(exe),
        q(sweep_copy),
        q(out),
    )
}

/// Validates, then submits the unfinished shards as an array job and the collate job.
pub fn submit(opts: &SlurmOptions) -> Result<SubmitOutcome, HarnessError> {
    let (graph, text) = load_sweep(&opts.config)?;
    let graph = opts.narrowing.apply(&graph)?;
    let n_train = graph.trains.len() as u64;
    if opts.shards == 0 || opts.shards > n_train {
        return Err(HarnessError::Invalid {
            what: "--slurm".into(),
            value: opts.shards.to_string(),
            accepted: format!(
                "1 to {n_train} shards: the sweep has {n_train} training job(s), and a shard \
                 is a set of trainings with their evaluations"
            ),
        });
    }
    let sbatch = find_program(&opts.sbatch).ok_or_else(|| HarnessError::Invalid {
        what: "sbatch".into(),
        value: format!("`{}` (not found)", opts.sbatch),
        accepted: "Slurm's sbatch on PATH (Debian package slurm-client) or --sbatch PATH; \
                   for a one-node cluster on this machine: scripts/slurm_local.sh start"
            .into(),
    })?;
    let out = std::path::absolute(&opts.out).map_err(io_err(&opts.out))?;
    let exe = std::path::absolute(&opts.exe).map_err(io_err(&opts.exe))?;
    let mut notes = Vec::new();
    if out.starts_with("/tmp") || out.starts_with("/var/tmp") {
        notes.push(format!(
            "warning: {} is under /tmp, which other nodes of a cluster do not see; fine for a \
             one-node cluster, otherwise use a shared file system",
            out.display()
        ));
    }
    // Which shards still have work, and which are running now (never submitted twice).
    let mut tasks = Vec::new();
    for index in 0..opts.shards {
        let s = Shard {
            index,
            count: opts.shards,
        };
        let row = shard_row(&graph, &out, s)?;
        match row.state {
            ShardState::Done => {}
            ShardState::Running => notes.push(format!(
                "shard {s} is still running ({}); not submitted again",
                row.record
                    .as_ref()
                    .and_then(|r| r.slurm_job.clone())
                    .unwrap_or_else(|| "no Slurm job id".into())
            )),
            _ => tasks.push(index),
        }
    }
    if tasks.is_empty() {
        notes.push(format!(
            "every shard of {} is done or running; nothing submitted (table: segbench table {})",
            graph.name,
            out.display()
        ));
        return Ok(SubmitOutcome {
            submission: None,
            notes,
            out,
        });
    }
    let threads = opts.threads.max(1);
    let array = array_spec(&tasks);
    // Ask the controller before queueing anything.
    let mut test = vec![
        "--test-only".to_string(),
        "--array".into(),
        array.clone(),
        "--cpus-per-task".into(),
        threads.to_string(),
    ];
    test.extend(opts.sbatch_args.iter().cloned());
    test.extend(["--wrap".into(), "true".into()]);
    run_sbatch(&sbatch, &test)?;

    let slurm_dir = out.join(SLURM_DIR);
    std::fs::create_dir_all(&slurm_dir).map_err(io_err(&slurm_dir))?;
    let copy = slurm_dir.join("sweep.toml");
    write_atomic(&copy, text.as_bytes())?;
    // `--status` reads the plan; write it now so it works before a task starts.
    write_plan(&out, &graph)?;
    let cwd = std::env::current_dir().map_err(io_err(Path::new(".")))?;
    let q = |p: &Path| shell_quote(&p.display().to_string());
    let task_cmd = task_command(&exe, &copy, &out, opts.shards, threads, &opts.narrowing);
    // `--parsable` job submission: our arguments, the user's, then the wrapped command.
    let submit_job = |ours: Vec<String>, log: &str, cmd: String| -> Result<String, HarnessError> {
        let mut args = vec!["--parsable".to_string()];
        args.extend(ours);
        args.extend([
            "--output".into(),
            slurm_dir.join(log).display().to_string(),
            "--chdir".into(),
            cwd.display().to_string(),
        ]);
        args.extend(opts.sbatch_args.iter().cloned());
        args.extend(["--wrap".into(), cmd]);
        Ok(run_sbatch(&sbatch, &args)?
            .split(';')
            .next()
            .unwrap_or_default()
            .to_string())
    };
    let array_job = submit_job(
        vec![
            "--job-name".into(),
            format!("segbench-{}", graph.name),
            "--array".into(),
            array,
            "--cpus-per-task".into(),
            threads.to_string(),
        ],
        "shard-%a.out",
        task_cmd,
    )?;
    let collate_cmd = format!(
        "{exe} table {o} && {exe} plot {o}",
        exe = q(&exe),
        o = q(&out)
    );
    let collate_job = submit_job(
        vec![
            "--job-name".into(),
            format!("segbench-{}-collate", graph.name),
            "--dependency".into(),
            format!("afterany:{array_job}"),
        ],
        "collate.out",
        collate_cmd,
    )?;
    let submission = Submission {
        shards: opts.shards,
        tasks,
        array_job,
        collate_job,
        sweep: copy.display().to_string(),
        sbatch_args: opts.sbatch_args.clone(),
        submitted: crate::regress::reference::utc_now(),
    };
    let log = slurm_dir.join(SUBMISSIONS);
    let mut all = read_submissions(&log)?;
    all.push(submission.clone());
    write_json_atomic(&log, &all)?;
    Ok(SubmitOutcome {
        submission: Some(submission),
        notes,
        out,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_task_command_passes_the_narrowing_to_the_shell_word_for_word() {
        let narrowing = Narrowing {
            seeds: Some(vec![1, 2]),
            variants: Some(vec!["DP+AWE (eps 0.1, hold 8)".into(), "it's".into()]),
            ..Default::default()
        };
        let cmd = task_command(
            Path::new("/opt/seg bench"),
            Path::new("/r/slurm/sweep.toml"),
            Path::new("/r"),
            4,
            1,
            &narrowing,
        );
        // The shell's words, as the task's segbench would receive them.
        let printed = std::process::Command::new("sh")
            .arg("-c")
            .arg(cmd.replacen("exec ", "printf '%s\\n' ", 1))
            .env("SLURM_ARRAY_TASK_ID", "3")
            .output()
            .unwrap();
        let words: Vec<String> = String::from_utf8(printed.stdout)
            .unwrap()
            .lines()
            .map(String::from)
            .collect();
        let expected = [
            "/opt/seg bench",
            "--threads",
            "1",
            "sweep",
            "/r/slurm/sweep.toml",
            "--out",
            "/r",
            "--shard",
            "3/4",
            "--seeds",
            "1,2",
            "--variant",
            "DP+AWE (eps 0.1, hold 8)",
            "--variant",
            "it's",
        ];
        assert_eq!(words, expected, "{cmd}");
    }

    #[test]
    fn array_specs_and_quoting() {
        assert_eq!(array_spec(&[0, 1, 2]), "0-2");
        assert_eq!(array_spec(&[0, 2, 3, 5]), "0,2-3,5");
        assert_eq!(array_spec(&[4]), "4");
        assert_eq!(shell_quote("a b"), "'a b'");
        assert_eq!(shell_quote("it's"), r"'it'\''s'");
        assert!(find_program("sh").is_some());
        assert!(find_program("/definitely/not/sbatch").is_none());
    }
}
