//! `segbench sweep`: argument handling and printing around [`crate::sweep`]'s expansion
//! and runner (`--dry-run` lists every job of the shard with its status).

use std::path::{Path, PathBuf};

use crate::error::HarnessError;
use crate::sweep::graph::load_sweep;
use crate::sweep::run::{run_sweep, RunOptions};
use crate::sweep::shard::Shard;
use crate::sweep::status::{plan_status, Status};

/// `segbench sweep CONFIG [--out DIR] [--shard i/n] [--dry-run] [--replace-stale]`.
///
/// Fails (after running everything it could) when any job failed.
pub fn run(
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
