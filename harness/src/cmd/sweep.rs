//! `segbench sweep`: argument handling and printing around [`crate::sweep`]'s expansion
//! and runner (`--dry-run` lists every job of the shard with its status), its Slurm
//! submission (`--slurm N`) and the per-shard state of a results directory (`--status`).

use std::path::{Path, PathBuf};

use crate::error::HarnessError;
use crate::sweep::graph::load_sweep;
use crate::sweep::run::{run_sweep, RunOptions};
use crate::sweep::shard::Shard;
use crate::sweep::shard_state::{recorded_counts, shard_rows, ShardState};
use crate::sweep::slurm::{submissions, submit, SlurmOptions};
use crate::sweep::status::{plan_status, Status};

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
    run_local(
        config,
        args.out.clone(),
        args.shard.as_deref(),
        args.dry_run,
        args.replace_stale,
    )
}

fn slurm(args: &SweepArgs, config: &Path, n: u64, threads: usize) -> Result<(), HarnessError> {
    let (graph, _) = load_sweep(config)?;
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

/// `segbench sweep CONFIG [--out DIR] [--shard i/n] [--dry-run] [--replace-stale]`.
///
/// Fails (after running everything it could) when any job failed.
fn run_local(
    config: &Path,
    out: Option<PathBuf>,
    shard: Option<&str>,
    dry_run: bool,
    replace_stale: bool,
) -> Result<(), HarnessError> {
    let (graph, text) = load_sweep(config)?;
    let out = out.unwrap_or_else(|| PathBuf::from("results").join(&graph.name));
    let shard: Shard = match shard {
        Some(s) => s.parse()?,
        None => Shard::default(),
    };
    let opts = RunOptions {
        out,
        shard,
        dry_run,
        progress: true,
        replace_stale,
    };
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
