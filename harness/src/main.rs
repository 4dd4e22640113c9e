//! The `segbench` command-line tool: the clap definition of every subcommand and the
//! dispatch to its module in [`segbench::cmd`]. Only this binary uses `anyhow`; library
//! errors are typed. Compute is single-threaded by default (`--threads`), because spinning
//! thread pools collapse on these 2-vCPU machines.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use mimalloc::MiMalloc;
use segbench::cmd;
use segbench::rollout::RolloutConfig;
use segbench_policies::api::parse_sets;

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
        #[arg(long, conflicts_with = "sweep")]
        task: Option<String>,
        /// The tasks of this sweep file (plug-ins included).
        #[arg(long)]
        sweep: Option<PathBuf>,
    },
    /// Check a task (native or `python:<module>:<Class>`) against the environment contract:
    /// determinism, seed sensitivity, misuse errors, horizon, expert success, keyposes.
    CheckTask {
        /// Task id (versioned or bare name, or a plug-in id).
        id: String,
        /// Expert seeds (demo seeds 0..N).
        #[arg(long, default_value_t = 20)]
        seeds: u64,
    },
    /// Collect scripted-expert demonstrations into a robomimic-layout HDF5 file.
    Collect {
        /// Task id (versioned or bare name).
        #[arg(long)]
        task: String,
        /// Number of successful demos to keep.
        #[arg(long, default_value_t = 100)]
        episodes: usize,
        /// First env seed (default 0, the training demos' start; e.g. 50000 for a
        /// held-out set). Every seed tried stays below the evaluation seeds (100000+).
        #[arg(long, default_value_t = 0)]
        first_seed: u64,
        /// Output HDF5 path (a new one: an existing file needs --force).
        #[arg(long)]
        out: PathBuf,
        /// Replace an existing --out file (it stays as it was unless the collection succeeds).
        #[arg(long)]
        force: bool,
    },
    /// Train a policy on demonstrations; writes model.safetensors + sidecar + train_info.json.
    Train {
        /// Policy: a registered name, e.g. segdiff, dp, act, bc or coa (`segbench policies` lists them).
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
        /// Trace the first N episodes: per step observation, action, predicted trajectories,
        /// branch and telemetry, in `traces/` beside eval_info.json (README "Traces and the
        /// HTML report").
        #[arg(long, default_value_t = 0)]
        trace: usize,
        /// Output eval_info.json (default: next to the checkpoint); an existing file needs
        /// --force, and an input (the checkpoint, its sidecar, --demos) is never replaced.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Replace an existing eval_info.json.
        #[arg(long)]
        force: bool,
        /// The model's training demos (default: the file train_info.json beside the
        /// checkpoint names): SegDiff measures delta at an IS / SS other than the training
        /// one from them, once, and caches it beside the weights.
        #[arg(long)]
        demos: Option<PathBuf>,
    },
    /// Run a sweep (collect -> train -> eval jobs); resumable, `--shard i/n` splits it.
    Sweep(segbench::cmd::sweep::SweepArgs),
    /// Success table of a sweep (Markdown to stdout; table.md, table.csv, cells.csv in DIR).
    Table {
        /// Sweep output directory (results/<sweep>).
        dir: PathBuf,
        /// Also print (and write timing.md) success beside the per-control-step time split
        /// (interpolation / inversion / sampling / total), the paper's IS / SS table shape.
        #[arg(long)]
        timing: bool,
        /// Also print (and write speed.md) the commanded speed per segment phase against
        /// the demos', the DTE branch shares and episode lengths (SegDiff; the L study).
        #[arg(long)]
        speed: bool,
        /// Also print (and write paired.md) two rows compared episode by episode: per task
        /// and pooled, both success rates, the discordant episodes and the exact two-sided
        /// McNemar p-value. `A,B` are variant labels (as the table prints them, without a
        /// `(N demos)` suffix: every demo count is paired); repeatable.
        #[arg(long = "paired", value_name = "A,B")]
        paired: Vec<String>,
        /// Take the paper's numbers from this sweep file's `[paper]` (default: the plan's,
        /// i.e. those of the last sweep file run into DIR).
        #[arg(long, value_name = "SWEEP")]
        paper: Option<PathBuf>,
    },
    /// Two evaluations (eval_info.json files or their directories) of the same task and
    /// episode seeds compared episode by episode (exact two-sided McNemar test).
    Paired {
        /// First evaluation (A).
        a: PathBuf,
        /// Second evaluation (B).
        b: PathBuf,
    },
    /// Sampling fit of checkpoints on demonstrations: samples from fresh seeded noise under
    /// demo observations against the policy's training targets (SegDiff: keypose and
    /// trajectory errors in mm / degrees); a Markdown table, `--out` the typed reports.
    Fit {
        /// Checkpoints (weights files or training directories).
        #[arg(required_unless_present = "sweep")]
        checkpoints: Vec<PathBuf>,
        /// Every finished model of this sweep output directory instead (reports in
        /// DIR/fit/, resumable; table per training variant in DIR/fit.md).
        #[arg(long, conflicts_with_all = ["checkpoints", "demos", "max_demos", "out", "force"])]
        sweep: Option<PathBuf>,
        /// With --sweep: also measure on these demo files, each on the models of its task
        /// (e.g. `collect --first-seed 50000`).
        #[arg(long, requires = "sweep")]
        held_out: Vec<PathBuf>,
        /// Demo file of the checkpoints' task (default: each model's training demos, from
        /// train_info.json beside its weights).
        #[arg(long)]
        demos: Option<PathBuf>,
        /// Only the first N demos (default: all of `--demos`; the trained count otherwise).
        #[arg(long)]
        max_demos: Option<usize>,
        /// Samples measured per checkpoint, evenly strided; 0 = every sample.
        #[arg(long, default_value_t = 2048)]
        samples: usize,
        /// Denoising steps (default: the model's stored inference setting).
        #[arg(long)]
        sampling_steps: Option<usize>,
        /// Noise seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Rows per network call (speed; each sample's noise is the same at any batch size,
        /// so the results differ only by float rounding).
        #[arg(long, default_value_t = 256)]
        batch_size: usize,
        /// Write the reports (JSON list) here.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Replace an existing `--out`.
        #[arg(long)]
        force: bool,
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
    /// One static HTML page of a sweep (tables, plots, traces, training curves, machine):
    /// writes DIR/report.html.
    Report {
        /// Sweep output directory (results/<sweep>).
        dir: PathBuf,
    },
    /// Figure of one traced episode (`eval --trace N` writes traces/episode_NNNN.json.gz).
    PlotTrace {
        /// The trace file.
        trace: PathBuf,
        /// A second trace drawn beside it (e.g. a failure next to a success).
        #[arg(long)]
        against: Option<PathBuf>,
        /// Demo dataset whose paths are drawn underneath.
        #[arg(long)]
        demos: Option<PathBuf>,
        /// Output PNG (default: the trace's path with .png).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Run a sweep and check its success rates against a committed reference CSV (fails on a
    /// significant drop); `--update` rewrites the reference.
    Regress(segbench::cmd::regress::RegressArgs),
    /// List registered policies.
    Policies,
    /// Print each demo's keyposes (segment ends) under PerAct's rule or AWE's waypoint
    /// selection, and the keypose:frame ratio.
    Keyposes {
        /// Demo file (segbench's own or a robomimic low-dim dataset).
        #[arg(long, visible_alias = "demos")]
        dataset: PathBuf,
        /// `peract` (SegDiff's default) or `awe`.
        #[arg(long, default_value = "peract")]
        method: String,
        /// AWE error budget in metres + radians (the authors' RoboMimic value 0.005).
        #[arg(long, default_value_t = 0.005)]
        eps: f64,
        /// AWE selection: `dp` (exact, the authors' default) or `greedy`.
        #[arg(long, default_value = "dp")]
        selection: String,
        /// Only the first N demos.
        #[arg(long)]
        max_demos: Option<usize>,
        /// Also draw one demo's path with both methods' keyposes into this PNG.
        #[arg(long)]
        plot: Option<PathBuf>,
        /// The demo --plot draws.
        #[arg(long, default_value_t = 0)]
        demo: usize,
    },
    /// Replay a dataset's actions open loop from each demo's recorded start and report how
    /// many still succeed (the replay gate sweeps run before training).
    Replay {
        /// Demo file (segbench's own or a robomimic low-dim dataset).
        #[arg(long, visible_alias = "demos")]
        dataset: PathBuf,
        /// Task to replay in (default: the one the file records).
        #[arg(long)]
        task: Option<String>,
        /// Only the first N demos.
        #[arg(long)]
        max_demos: Option<usize>,
        /// Share of demos that must succeed, in [0, 1].
        #[arg(long, default_value_t = segbench::cmd::replay::DEFAULT_MIN_SUCCESS)]
        min_success: f64,
        /// Also write the report (JSON) here.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Check (`--check`) or record the SHA-256 seal in a dataset's user block: readers refuse
    /// a sealed file whose bytes changed; seal one you edited on purpose with another tool.
    Seal {
        /// Dataset files segbench wrote.
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Only verify and report; change nothing.
        #[arg(long)]
        check: bool,
    },
    /// Measure performance (benchmarks, not tests): env steps/s, policy training samples/s
    /// and per-control-step latency, against a PyTorch reference when one is installed.
    Bench(segbench::cmd::bench::BenchArgs),
}

fn main() -> Result<()> {
    // An error that reaches the user is a message (what failed, with its causes), not a
    // stack: anyhow captures a backtrace for every error when RUST_BACKTRACE is set (as on
    // our machines) and prints it after the message. Library backtraces stay off unless
    // asked for with RUST_LIB_BACKTRACE=1; panics still honour RUST_BACKTRACE. Set before any
    // thread starts, so no other thread reads the environment meanwhile.
    if std::env::var_os("RUST_LIB_BACKTRACE").is_none() {
        std::env::set_var("RUST_LIB_BACKTRACE", "0");
    }
    // A reader that stops early (`segbench table DIR | head`) ends us quietly, as it ends
    // other Unix tools: Rust ignores SIGPIPE, so `print!` would panic on the closed pipe.
    // SAFETY: called before any other thread exists; SIG_DFL is a valid disposition.
    #[cfg(unix)]
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = Cli::parse();
    // A misspelt SEGBENCH_SIMD would otherwise be ignored and the run go on at another
    // kernel level than asked.
    segbench_policies::nets::simd::check_env()?;
    let threads = cli.threads.max(1);
    segbench_policies::set_compute_threads(threads).map_err(|e| anyhow::anyhow!("{e}"))?;
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global()
        .context("configuring the thread pool")?;
    match cli.cmd {
        Cmd::CheckTask { id, seeds } => cmd::check_task::run(&id, seeds)?,
        Cmd::Tasks {
            check_experts,
            seeds,
            task,
            sweep,
        } => {
            // A sweep's task list, as written there (bare names and plug-in ids alike).
            let task = match sweep {
                Some(p) => Some(segbench::sweep::config::read(&p)?.0.tasks.join(",")),
                None => task,
            };
            cmd::tasks::run(check_experts, seeds, task.as_deref())?
        }
        Cmd::Collect {
            task,
            episodes,
            first_seed,
            out,
            force,
        } => cmd::collect::run(&task, episodes, first_seed, &out, force)?,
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
        } => cmd::train::run(&cmd::train::TrainJob {
            policy,
            task,
            demos,
            max_demos,
            profile,
            config,
            sets: parse_sets(&sets)?,
            seed,
            out,
            dump_recon,
        })?,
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
            trace,
            out,
            force,
            demos,
        } => {
            let overrides = cmd::eval::EvalOverrides {
                mode,
                eta,
                delta,
                inversion_steps,
                sampling_steps,
                sets: parse_sets(&sets)?,
            };
            let rollout = RolloutConfig {
                episodes,
                n_envs,
                trace,
                ..Default::default()
            };
            cmd::eval::run(checkpoint, task, overrides, rollout, out, demos, force)?
        }
        Cmd::Sweep(args) => cmd::sweep::run(&args, threads)?,
        Cmd::Table {
            dir,
            timing,
            speed,
            paired,
            paper,
        } => cmd::table::run(&dir, timing, speed, &paired, paper.as_deref())?,
        Cmd::Paired { a, b } => cmd::paired::run_files(&a, &b)?,
        Cmd::Fit {
            sweep: Some(dir),
            held_out,
            samples,
            sampling_steps,
            seed,
            batch_size,
            ..
        } => cmd::fit_sweep::run(cmd::fit_sweep::SweepFitJob {
            dir,
            held_out,
            request: segbench_policies::fit::FitRequest {
                max_samples: samples,
                sampling_steps,
                seed,
                batch_size,
            },
        })?,
        Cmd::Fit {
            checkpoints,
            demos,
            max_demos,
            samples,
            sampling_steps,
            seed,
            batch_size,
            out,
            force,
            ..
        } => cmd::fit::run(cmd::fit::FitJob {
            checkpoints,
            demos,
            max_demos,
            request: segbench_policies::fit::FitRequest {
                max_samples: samples,
                sampling_steps,
                seed,
                batch_size,
            },
            out,
            force,
        })?,
        Cmd::Plot {
            dir,
            extra_x,
            recon_variant,
        } => cmd::plot::run(&dir, &extra_x, recon_variant.as_deref())?,
        Cmd::Report { dir } => cmd::report::run(&dir)?,
        Cmd::PlotTrace {
            trace,
            against,
            demos,
            out,
        } => cmd::report::plot_trace(&trace, against.as_deref(), demos.as_deref(), out)?,
        Cmd::Regress(args) => cmd::regress::run(&args, threads)?,
        Cmd::Policies => cmd::policies::run(),
        Cmd::Keyposes {
            dataset,
            method,
            eps,
            selection,
            max_demos,
            plot,
            demo,
        } => cmd::keyposes::run(&cmd::keyposes::KeyposeJob {
            dataset,
            method: cmd::keyposes::parse_method(&method)?,
            eps,
            selection: cmd::keyposes::parse_selection(&selection)?,
            max_demos,
            plot,
            plot_demo: demo,
        })?,
        Cmd::Replay {
            dataset,
            task,
            max_demos,
            min_success,
            out,
        } => cmd::replay::run(
            &cmd::replay::ReplayJob {
                dataset,
                task,
                max_demos,
                min_success,
            },
            out.as_deref(),
        )?,
        Cmd::Seal { files, check } => cmd::seal::run(&files, check)?,
        Cmd::Bench(args) => cmd::bench::run(&args, threads)?,
    }
    Ok(())
}
