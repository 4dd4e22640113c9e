//! `segbench sweep`: argument handling and printing around [`crate::sweep`]'s expansion
//! and runner (`--dry-run` lists every job of the shard with its status), its Slurm
//! submission (`--slurm N`), its worker processes (`--jobs N`, [`crate::sweep::workers`])
//! and the per-shard state of a results directory (`--status`).

use std::path::{Path, PathBuf};

use crate::error::HarnessError;
use crate::limits::MAX_JOBS;
use crate::sweep::graph::{load_sweep, JobGraph};
use crate::sweep::narrow::Narrowing;
use crate::sweep::run::{run_sweep, RunOptions};
use crate::sweep::shard::Shard;
use crate::sweep::shard_state::{self, recorded_counts, shard_rows, ShardState};
use crate::sweep::slurm::{submissions, submit, SlurmOptions};
use crate::sweep::status::{plan_status, Status};
use crate::sweep::workers::{parse_worker, partition, run_children};

/// `segbench sweep` arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct SweepArgs {
    /// Sweep file (configs/sweeps/*.toml).
    #[arg(required_unless_present = "status")]
    pub config: Option<PathBuf>,
    /// Output directory (default `results/<sweep name>`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Run only shard i of n (0-based, e.g. 0/4), split by training-job key.
    #[arg(long, conflicts_with = "slurm")]
    pub shard: Option<String>,
    /// Print the jobs and whether each is finished; run nothing.
    #[arg(long, conflicts_with = "slurm")]
    pub dry_run: bool,
    /// Re-run job directories holding results of another configuration.
    #[arg(long)]
    pub replace_stale: bool,
    /// Submit the sweep to Slurm as an array of N shards plus a collate job (table and
    /// plots); a rerun submits only the shards that are not done. OUT must be on a file
    /// system every node sees.
    #[arg(long, value_name = "N")]
    pub slurm: Option<u64>,
    /// An extra sbatch argument for both jobs (repeatable), e.g. `--sbatch-arg=--time=4:00:00`.
    #[arg(
        long = "sbatch-arg",
        value_name = "ARG",
        allow_hyphen_values = true,
        requires = "slurm"
    )]
    pub sbatch_args: Vec<String>,
    /// The sbatch program (default: `sbatch` on PATH, or $SBATCH).
    #[arg(long, requires = "slurm")]
    pub sbatch: Option<String>,
    /// Print the state of every shard of the results directory DIR (done / running /
    /// failed / killed / missing) from its files; needs no cluster.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["config", "slurm", "shard", "dry_run"])]
    pub status: Option<PathBuf>,
    /// Run the sweep (or its `--shard`) as N single-threaded worker processes, each taking
    /// whole training jobs with their evaluations; results are byte-identical to `--jobs 1`.
    #[arg(long, default_value_t = 1, value_name = "N", conflicts_with = "slurm")]
    pub jobs: usize,
    /// Run only these tasks of the sweep file (comma-separated, bare or versioned ids);
    /// every value must be one the file has. Keys and results are the full sweep's.
    #[arg(
        long,
        value_delimiter = ',',
        value_name = "TASKS",
        conflicts_with = "status"
    )]
    pub tasks: Vec<String>,
    /// Run only these demo counts of the sweep file (comma-separated).
    #[arg(
        long,
        value_delimiter = ',',
        value_name = "N",
        conflicts_with = "status"
    )]
    pub demos: Vec<usize>,
    /// Run only these training seeds of the sweep file (comma-separated).
    #[arg(
        long,
        value_delimiter = ',',
        value_name = "SEEDS",
        conflicts_with = "status"
    )]
    pub seeds: Vec<u64>,
    /// Run only this variant (row label; repeatable, one label per flag since labels may
    /// hold commas).
    #[arg(long = "variant", value_name = "LABEL", conflicts_with = "status")]
    pub variants: Vec<String>,
    /// Internal: run worker i of n of a `--jobs n` run (set by the parent process).
    #[arg(long, hide = true, conflicts_with_all = ["slurm", "dry_run"])]
    pub worker: Option<String>,
    /// Internal: worker i's training keys, comma-separated (set by the parent, which splits
    /// only the unfinished trainings, so a resumed run stays balanced).
    #[arg(long, hide = true, requires = "worker")]
    pub worker_keys: Option<String>,
}

impl SweepArgs {
    /// The narrowing of `--tasks` / `--demos` / `--seeds` / `--variant`.
    fn narrowing(&self) -> Result<Narrowing, HarnessError> {
        Narrowing::from_flags(&self.tasks, &self.demos, &self.seeds, &self.variants)
    }
}

/// Loads a sweep file and applies the command line's narrowing.
fn load_narrowed(args: &SweepArgs, config: &Path) -> Result<(JobGraph, String), HarnessError> {
    let narrowing = args.narrowing()?;
    let (graph, text) = load_sweep(config)?;
    Ok((narrowing.apply(&graph)?, text))
}

/// `segbench sweep ...`.
pub fn run(args: &SweepArgs, threads: usize) -> Result<(), HarnessError> {
    if let Some(dir) = &args.status {
        return status(dir);
    }
    let config = args
        .config
        .as_deref()
        .ok_or_else(|| HarnessError::Invalid {
            what: "sweep file".into(),
            value: "none".into(),
            accepted: "a sweep file (configs/sweeps/*.toml), or --status DIR".into(),
        })?;
    if let Some(n) = args.slurm {
        return slurm(args, config, n, threads);
    }
    run_local(args, config, threads)
}

fn slurm(args: &SweepArgs, config: &Path, n: u64, threads: usize) -> Result<(), HarnessError> {
    let (graph, _) = load_narrowed(args, config)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("results").join(&graph.name));
    let opts = SlurmOptions {
        config: config.to_path_buf(),
        out,
        shards: n,
        sbatch: args
            .sbatch
            .clone()
            .or_else(|| std::env::var("SBATCH").ok())
            .unwrap_or_else(|| "sbatch".into()),
        sbatch_args: args.sbatch_args.clone(),
        threads,
        exe: std::env::current_exe().map_err(crate::error::io_err(Path::new("segbench")))?,
        narrowing: args.narrowing()?,
    };
    let o = submit(&opts)?;
    for n in &o.notes {
        eprintln!("{n}");
    }
    if let Some(s) = &o.submission {
        let dir = o.out.join(crate::sweep::slurm::SLURM_DIR);
        println!(
            "submitted array job {} (shards {} of {}) and collate job {} (table and plots once \
             the array ends)",
            s.array_job,
            crate::sweep::slurm::array_spec(&s.tasks),
            s.shards,
            s.collate_job
        );
        println!(
            "logs: {}/shard-<i>.out and {}/collate.out; results: {}",
            dir.display(),
            dir.display(),
            o.out.display()
        );
        println!(
            "state: segbench sweep --status {}; resubmit a failed or killed shard with the \
             same command",
            o.out.display()
        );
    }
    Ok(())
}

/// `segbench sweep --status DIR`.
fn status(dir: &Path) -> Result<(), HarnessError> {
    let subs = submissions(dir)?;
    let count = subs
        .last()
        .map(|s| s.shards)
        .or_else(|| recorded_counts(dir).first().copied())
        .unwrap_or(1);
    let (graph, rows) = shard_rows(dir, count)?;
    println!(
        "sweep {} in {}: {} shard(s)",
        graph.name,
        dir.display(),
        count
    );
    if let Some(n) = &graph.narrowed {
        println!("the last run was narrowed to {}", n.describe());
    }
    println!("| shard | state | jobs done | host | Slurm job | started | ended |");
    println!("|---|---|---:|---|---|---|---|");
    for r in &rows {
        let rec = r.record.as_ref();
        println!(
            "| {} | {} | {}/{} | {} | {} | {} | {} |",
            r.shard,
            r.state.label(),
            r.jobs_done,
            r.jobs,
            rec.map(|r| r.host.as_str()).unwrap_or("—"),
            rec.and_then(|r| r.slurm_job.as_deref()).unwrap_or("—"),
            rec.map(|r| r.started.as_str()).unwrap_or("—"),
            rec.and_then(|r| r.ended.as_deref()).unwrap_or("—"),
        );
    }
    let count_of = |st: ShardState| rows.iter().filter(|r| r.state == st).count();
    println!(
        "{} done, {} running, {} failed, {} killed, {} missing",
        count_of(ShardState::Done),
        count_of(ShardState::Running),
        count_of(ShardState::Failed),
        count_of(ShardState::Killed),
        count_of(ShardState::Missing)
    );
    if rows.iter().any(|r| r.state.needs_rerun()) {
        match subs.last() {
            Some(s) => println!(
                "resubmit the unfinished shards: segbench sweep {} --out {} --slurm {}{}",
                s.sweep,
                dir.display(),
                s.shards,
                s.sbatch_args
                    .iter()
                    .map(|a| format!(" --sbatch-arg={a}"))
                    .collect::<String>()
            ),
            None => println!(
                "rerun the unfinished shards with the same `segbench sweep ... --shard i/{count}` \
                 commands: finished jobs are skipped"
            ),
        }
    }
    Ok(())
}

/// `segbench sweep CONFIG [--out DIR] [--shard i/n] [--jobs N] [--dry-run] [--replace-stale]`.
///
/// Fails (after running everything it could) when any job failed.
fn run_local(args: &SweepArgs, config: &Path, threads: usize) -> Result<(), HarnessError> {
    let (dry_run, replace_stale) = (args.dry_run, args.replace_stale);
    if !(1..=MAX_JOBS).contains(&args.jobs) {
        return Err(HarnessError::Invalid {
            what: "--jobs".into(),
            value: args.jobs.to_string(),
            accepted: crate::limits::range(MAX_JOBS),
        });
    }
    let worker = args
        .worker
        .as_deref()
        .map(|w| parse_worker(w, "sweep"))
        .transpose()?;
    let (graph, text) = load_narrowed(args, config)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("results").join(&graph.name));
    let shard: Shard = match &args.shard {
        Some(s) => s.parse()?,
        None => Shard::default(),
    };
    let opts = RunOptions {
        out,
        shard,
        dry_run,
        progress: true,
        replace_stale,
        worker,
        worker_keys: args.worker_keys.as_deref().map(|k| {
            k.split(',')
                .filter(|k| !k.is_empty())
                .map(String::from)
                .collect()
        }),
    };
    if args.jobs > 1 && !dry_run && worker.is_none() {
        return run_workers(args, config, &graph, &text, &opts, threads);
    }
    if dry_run {
        let lines = plan_status(&graph, opts.shard, &opts.out)?;
        println!(
            "sweep {} ({}): {} variants x {} tasks; {} collect, {} train, {} eval jobs in total",
            graph.name,
            config.display(),
            graph.variants.len(),
            graph.tasks.len(),
            graph.collects.len(),
            graph.trains.len(),
            graph.evals.len()
        );
        if !graph.description.is_empty() {
            println!("{}", graph.description.trim());
        }
        if let Some(n) = &graph.narrowed {
            println!(
                "narrowed to {} (keys and directories are the full sweep's)",
                n.describe()
            );
        }
        println!("shard {shard}, output {}:", opts.out.display());
        for l in &lines {
            let st = match &l.status {
                Status::Done => "done".to_string(),
                Status::Pending => "todo".to_string(),
                Status::Stale(k) => format!("STALE (holds {})", &k[..k.len().min(16)]),
            };
            println!("  {st:5} {}  -> {}", l.job, l.path.display());
        }
        let todo = lines.iter().filter(|l| l.status != Status::Done).count();
        println!("{todo} of {} jobs of this shard to run", lines.len());
        // Also reports stale directories as an error, exactly as a real run would.
        run_sweep(&graph, &text, &opts)?;
        return Ok(());
    }
    let summary = run_sweep(&graph, &text, &opts)?;
    if summary.failed.is_empty() {
        return Ok(());
    }
    eprintln!("{} job(s) failed:", summary.failed.len());
    for f in &summary.failed {
        eprintln!("  {} {}: {}", f.kind, f.job, f.error);
    }
    Err(HarnessError::Invalid {
        what: format!("sweep `{}`", graph.name),
        value: format!("{} failed job(s)", summary.failed.len()),
        accepted: "every job succeeding (fix the cause and rerun: finished jobs are skipped)"
            .into(),
    })
}

/// `--jobs N`: checks the shard as a real run would (stale directories, observation fields),
/// records the shard as started, runs N `sweep --worker i/N` children of this executable,
/// and records the shard's end.
fn run_workers(
    args: &SweepArgs,
    config: &Path,
    graph: &JobGraph,
    text: &str,
    opts: &RunOptions,
    threads: usize,
) -> Result<(), HarnessError> {
    // A dry run of the whole shard: the checks of a real run, before any child starts. Its
    // summary lists the unfinished trainings (the model or one of its evaluations missing):
    // only those are split, so a resumed run gives every worker a share of what is left;
    // each child gets its keys from here rather than splitting again from statuses it
    // would read a moment later.
    let summary = run_sweep(
        graph,
        text,
        &RunOptions {
            dry_run: true,
            ..opts.clone()
        },
    )?;
    let exe = std::env::current_exe().map_err(crate::error::io_err(Path::new("segbench")))?;
    let keys: Vec<&str> = summary
        .unfinished_trains
        .iter()
        .map(String::as_str)
        .collect();
    let parts = partition(graph, &keys, args.jobs);
    let n = parts.len();
    std::fs::create_dir_all(&opts.out).map_err(crate::error::io_err(&opts.out))?;
    let record = shard_state::write_started(&opts.out, opts.shard)?;
    let t0 = std::time::Instant::now();
    let failed = run_children(&exe, &parts, |i| {
        let mut cmd = std::process::Command::new(&exe);
        cmd.arg("--threads")
            .arg(threads.max(1).to_string())
            .arg("sweep")
            .arg(config)
            .arg("--out")
            .arg(&opts.out)
            .arg("--shard")
            .arg(opts.shard.to_string())
            .arg("--worker")
            .arg(format!("{i}/{n}"))
            .arg("--worker-keys")
            .arg(parts[i].join(","))
            .args(graph.narrowed.iter().flat_map(|n| n.to_args()));
        if opts.replace_stale {
            cmd.arg("--replace-stale");
        }
        cmd
    })?;
    shard_state::write_ended(&opts.out, opts.shard, record, failed.len())?;
    println!(
        "sweep {} shard {}: {} worker(s) in {:.1}s{}",
        graph.name,
        opts.shard,
        parts.iter().filter(|p| !p.is_empty()).count(),
        t0.elapsed().as_secs_f64(),
        if failed.is_empty() {
            String::new()
        } else {
            format!("; failed: {}", failed.join(", "))
        }
    );
    if failed.is_empty() {
        Ok(())
    } else {
        Err(HarnessError::Invalid {
            what: format!("sweep `{}`", graph.name),
            value: format!("{} failed (their output is above)", failed.join(", ")),
            accepted: "every worker succeeding (fix the cause and rerun: finished jobs are \
                       skipped)"
                .into(),
        })
    }
}
