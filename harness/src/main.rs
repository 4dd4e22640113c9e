//! The `segbench` command-line tool: a thin clap front end over the harness library.
//!
//! Only this binary uses `anyhow`; library errors are typed. Compute is single-threaded by
//! default (`--threads`), because spinning thread pools collapse on these 2-vCPU machines.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use mimalloc::MiMalloc;
use segbench::progress;

#[global_allocator]
static GLOBAL: MiMalloc = MiMalloc;

#[derive(Parser)]
#[command(
    name = "segbench",
    version,
    about = "Benchmark harness for robot imitation-learning policies (SegDiff, DP, ACT)"
)]
struct Cli {
    /// Compute threads (rayon pool for env stepping and the ML backend). Default 1.
    #[arg(long, global = true, default_value_t = 1)]
    threads: usize,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// List registered tasks (horizon, observation size, keypose count), or check experts.
    Tasks {
        /// Run each task's scripted expert and print its success rate.
        #[arg(long)]
        check_experts: bool,
        /// Seeds per task for --check-experts (demo seeds 0..N).
        #[arg(long, default_value_t = 100)]
        seeds: u64,
        /// Only these tasks (comma-separated ids); default all native tasks.
        #[arg(long)]
        task: Option<String>,
    },
    /// Collect scripted-expert demonstrations into a robomimic-layout HDF5 file.
    Collect {
        /// Task id (versioned or bare name).
        #[arg(long)]
        task: String,
        /// Number of successful demos to keep.
        #[arg(long, default_value_t = 100)]
        episodes: usize,
        /// Output HDF5 path.
        #[arg(long)]
        out: PathBuf,
    },
    /// Train a policy on demonstrations; writes model.safetensors + sidecar + train_info.json.
    Train {
        /// Policy: segdiff, dp or act (see `segbench policies`).
        #[arg(long)]
        policy: String,
        /// Task id (checked against the dataset).
        #[arg(long)]
        task: Option<String>,
        /// Demo file (robomimic-layout HDF5): segbench's own (`collect`), or a real robomimic
        /// low-dim dataset (Lift / PickPlaceCan / NutAssemblySquare, 7-d OSC_POSE actions),
        /// converted on load. `--dataset` is the same flag.
        #[arg(long, visible_alias = "dataset")]
        demos: PathBuf,
        /// Use only the first N demos (an error if the file holds fewer).
        #[arg(long)]
        max_demos: Option<usize>,
        /// Training seed (paper: 0, 1, 2).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Hyperparameter profile: quick (CI scale) or paper.
        #[arg(long, default_value = "quick")]
        profile: String,
        /// TOML file overriding profile fields.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Dotted overrides, e.g. --set interp_len=50 --set inference.eta=0.5.
        #[arg(long = "set")]
        sets: Vec<String>,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        /// Write per-sample DDIM reconstruction RMSE (SegDiff) to this CSV.
        #[arg(long)]
        dump_recon: Option<PathBuf>,
    },
    /// Evaluate a checkpoint on held-out seeds (100000 + i); writes eval_info.json.
    Eval {
        /// Checkpoint (model.safetensors or its directory).
        #[arg(long)]
        checkpoint: PathBuf,
        /// Task (default: the checkpoint's).
        #[arg(long)]
        task: Option<String>,
        /// SegDiff inference mode: rand, inv or dte.
        #[arg(long)]
        mode: Option<String>,
        /// SegDiff update factor eta.
        #[arg(long)]
        eta: Option<f32>,
        /// SegDiff threshold: max, 2max, p99, p95 or a number.
        #[arg(long)]
        delta: Option<String>,
        /// DDIM inversion steps (IS).
        #[arg(long)]
        inversion_steps: Option<usize>,
        /// DDIM sampling steps (SS).
        #[arg(long)]
        sampling_steps: Option<usize>,
        /// Other inference overrides key=value.
        #[arg(long = "set")]
        sets: Vec<String>,
        /// Episodes.
        #[arg(long, default_value_t = 25)]
        episodes: usize,
        /// Environments in lockstep (policy batch).
        #[arg(long, default_value_t = 25)]
        n_envs: usize,
        /// Output eval_info.json (default: next to the checkpoint).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Run a sweep (collect -> train -> eval jobs); resumable, `--shard i/n` splits it.
    Sweep {
        /// Sweep file (configs/sweeps/*.toml).
        config: PathBuf,
        /// Output directory (default results/<sweep name>).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Run only shard i of n (0-based, e.g. 0/4), split by training-job key.
        #[arg(long)]
        shard: Option<String>,
        /// Print the jobs and whether each is finished; run nothing.
        #[arg(long)]
        dry_run: bool,
        /// Re-run job directories holding results of another configuration.
        #[arg(long)]
        replace_stale: bool,
    },
    /// Success table of a sweep (Markdown to stdout; table.md, table.csv, cells.csv in DIR).
    Table {
        /// Sweep output directory (results/<sweep>).
        dir: PathBuf,
    },
    /// PNG plots of a sweep into DIR/plots (ablation curves, recon histograms, learning curves).
    Plot {
        /// Sweep output directory (results/<sweep>).
        dir: PathBuf,
        /// Extra curve axes (training or inference keys), besides interp_len, eta,
        /// train_steps and n_demos.
        #[arg(long = "x")]
        extra_x: Vec<String>,
        /// Variant whose models give the reconstruction histogram (default: the first with data).
        #[arg(long)]
        recon_variant: Option<String>,
    },
    /// Run a sweep and check its success rates against a committed reference CSV (fails on a
    /// significant drop); `--update` rewrites the reference.
    Regress(segbench::regress::RegressArgs),
    /// List registered policies.
    Policies,
    /// Measure performance (benchmarks, not tests): env steps/s, policy training samples/s
    /// and per-control-step latency, against a PyTorch reference when one is installed.
    Bench(segbench::bench::cli::BenchArgs),
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    segbench_policies::set_compute_threads(cli.threads.max(1))
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    rayon::ThreadPoolBuilder::new()
        .num_threads(cli.threads.max(1))
        .build_global()
        .context("configuring the thread pool")?;
    match cli.cmd {
        Cmd::Tasks {
            check_experts,
            seeds,
            task,
        } => cmd_tasks(check_experts, seeds, task),
        Cmd::Collect {
            task,
            episodes,
            out,
        } => {
            let report = segbench::collect::collect(&task, episodes, &out, true)?;
            println!(
                "wrote {} demos ({} attempts, {} failed) of {} to {}",
                report.kept,
                report.attempts,
                report.attempts - report.kept,
                report.task,
                out.display()
            );
            Ok(())
        }
        Cmd::Train {
            policy,
            task,
            demos,
            max_demos,
            seed,
            profile,
            config,
            sets,
            out,
            dump_recon,
        } => {
            let job = segbench::train_cmd::TrainJob {
                policy,
                task,
                demos,
                max_demos,
                profile,
                config,
                sets: segbench_policies::registry::parse_sets(&sets)?,
                seed,
                out: out.clone(),
                dump_recon,
            };
            let bar = progress::bar(1, &format!("train {}", job.policy));
            let info = segbench::train_cmd::train(&job, &mut |p| {
                bar.set_length(p.total);
                bar.set_position(p.step);
                bar.set_message(format!("train {} loss {:.4}", job.policy, p.mean_loss));
            })?;
            bar.finish_and_clear();
            println!("{}", serde_json::to_string_pretty(&info["summary"])?);
            println!(
                "wrote {}",
                segbench::train_cmd::weights_path(&out).display()
            );
            Ok(())
        }
        Cmd::Eval {
            checkpoint,
            task,
            mode,
            eta,
            delta,
            inversion_steps,
            sampling_steps,
            sets,
            episodes,
            n_envs,
            out,
        } => {
            let mut overrides = segbench_policies::registry::parse_sets(&sets)?;
            let mut push = |k: &str, v: Option<String>| {
                if let Some(v) = v {
                    overrides.push((k.to_string(), v));
                }
            };
            push("mode", mode);
            push("eta", eta.map(|v| v.to_string()));
            push("delta", delta);
            push("inversion_steps", inversion_steps.map(|v| v.to_string()));
            push("sampling_steps", sampling_steps.map(|v| v.to_string()));
            let weights = segbench::eval_cmd::resolve_checkpoint(&checkpoint);
            let out = out.unwrap_or_else(|| {
                weights
                    .parent()
                    .map(|p| p.join("eval_info.json"))
                    .unwrap_or_else(|| PathBuf::from("eval_info.json"))
            });
            let job = segbench::eval_cmd::EvalJob {
                checkpoint,
                task,
                overrides,
                rollout: segbench::rollout::RolloutConfig {
                    episodes,
                    n_envs,
                    ..Default::default()
                },
                out: Some(out.clone()),
            };
            let bar = progress::bar(episodes as u64, "eval");
            let (mut ok, mut done) = (0usize, 0usize);
            let info = segbench::eval_cmd::eval(&job, &mut |r| {
                done += 1;
                ok += usize::from(r.success);
                bar.set_message(format!("eval success {ok}/{done}"));
                bar.inc(1);
            })?;
            bar.finish_and_clear();
            let agg = &info["aggregated"];
            println!(
                "{} on {}: success {:.1}% over {} episodes ({:.1} ms/step policy latency)",
                info["policy"].as_str().unwrap_or("?"),
                info["task"].as_str().unwrap_or("?"),
                agg["pc_success"].as_f64().unwrap_or(0.0),
                agg["n_episodes"],
                agg["mean_latency_ms"].as_f64().unwrap_or(0.0)
            );
            println!("wrote {}", out.display());
            Ok(())
        }
        Cmd::Sweep {
            config,
            out,
            shard,
            dry_run,
            replace_stale,
        } => Ok(segbench::sweep::cli::sweep(
            &config,
            out,
            shard.as_deref(),
            dry_run,
            replace_stale,
        )?),
        Cmd::Table { dir } => Ok(segbench::sweep::cli::table(&dir)?),
        Cmd::Plot {
            dir,
            extra_x,
            recon_variant,
        } => Ok(segbench::sweep::cli::plot(
            &dir,
            &extra_x,
            recon_variant.as_deref(),
        )?),
        Cmd::Regress(args) => Ok(segbench::regress::cli(&args, cli.threads.max(1))?),
        Cmd::Policies => {
            for p in segbench_policies::registry::POLICIES {
                println!("{:10} {}", p.name, p.about);
            }
            Ok(())
        }
        Cmd::Bench(args) => Ok(segbench::bench::cli::run(&args, cli.threads.max(1))?),
    }
}

fn cmd_tasks(check_experts: bool, seeds: u64, task: Option<String>) -> Result<()> {
    use segbench_envs::registry::{Backend, TASKS};
    let selected: Vec<String> = match &task {
        Some(list) => list.split(',').map(|s| s.trim().to_string()).collect(),
        None => TASKS
            .iter()
            .filter(|t| t.backend == Backend::Native || !check_experts)
            .map(|t| t.id.to_string())
            .collect(),
    };
    if !check_experts {
        println!("| task | backend | horizon | obs dim | keyposes (expert, seed 0) |");
        println!("|---|---|---:|---:|---:|");
        for r in segbench::tasks_cmd::task_rows() {
            if task.is_some() && !selected.iter().any(|s| r.id.starts_with(s.as_str())) {
                continue;
            }
            let opt = |v: Option<usize>| v.map_or("-".to_string(), |v| v.to_string());
            println!(
                "| {} | {} | {} | {} | {} |{}",
                r.id,
                r.backend,
                r.max_steps,
                opt(r.obs_dim),
                opt(r.keyposes),
                r.note.map(|n| format!(" {n}")).unwrap_or_default()
            );
        }
        return Ok(());
    }
    let mut results = Vec::new();
    for id in &selected {
        let bar = progress::bar(seeds, &format!("expert {id}"));
        let mut ok = 0u64;
        let mut done = 0u64;
        let check = segbench::tasks_cmd::check_expert(id, seeds, &mut |s| {
            done += 1;
            ok += u64::from(s);
            bar.set_message(format!("expert {id} {ok}/{done}"));
            bar.inc(1);
        })?;
        bar.finish_and_clear();
        results.push(check);
    }
    println!("| task | expert success | episodes | mean steps | steps/s |");
    println!("|---|---:|---:|---:|---:|");
    let mut below = Vec::new();
    for c in &results {
        let rate = c.successes as f64 / c.episodes.max(1) as f64;
        if rate < 0.95 {
            below.push(c.id.clone());
        }
        println!(
            "| {} | {:.1}% | {} | {:.1} | {:.0} |",
            c.id,
            100.0 * rate,
            c.episodes,
            c.mean_steps,
            c.steps_per_s
        );
    }
    if !below.is_empty() {
        bail!("experts below 95% success: {}", below.join(", "));
    }
    Ok(())
}
