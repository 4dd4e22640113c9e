//! `segbench bench`: argument handling and orchestration around the measurements of
//! [`crate::bench`] (environments, policies, the PyTorch reference, the report).

use std::path::{Path, PathBuf};

use segbench_envs::registry::Backend;

use crate::bench::envs::bench_envs;
use crate::bench::policies::{bench_policies, PolicyBenchConfig};
use crate::bench::reference::{
    compare, default_python, run_reference, torch_spec, torch_version, TorchMode, TorchResults,
    INSTALL_HINT,
};
use crate::bench::report::{render_markdown, write_report, BenchReport, MachineInfo, TorchStatus};
use crate::error::HarnessError;

/// What `segbench bench` accepts as its target.
pub const TARGETS: &str = "envs, policies, all";

/// `segbench bench [envs|policies|all] [options]`.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// What to measure: `envs` (control steps/s of every task; robosuite too when built with
    /// `--features python`), `policies` (training samples/s and inference latency of
    /// SegDiff, DP, ACT and CoA, with the PyTorch reference) or `all`.
    #[arg(default_value = "all")]
    pub what: String,
    /// Episodes per task for `envs`.
    #[arg(long, default_value_t = 5)]
    pub episodes: u64,
    /// Only these tasks for `envs` (comma-separated ids; `python:<module>:<Class>` plug-ins
    /// too); default every registered task.
    #[arg(long, value_delimiter = ',')]
    pub env_tasks: Vec<String>,
    /// Native task whose demos train the policies and whose envs they drive.
    #[arg(long, default_value = "reach_target")]
    pub task: String,
    /// Expert demos to collect for the policy bench (10 reach_target demos give enough
    /// samples for the paper profiles' batch of 128).
    #[arg(long, default_value_t = 10)]
    pub demos: usize,
    /// Network sizes (registry profiles), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "quick,paper")]
    pub sizes: Vec<String>,
    /// Policies, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "segdiff,dp,act,coa")]
    pub policies: Vec<String>,
    /// Environments in lockstep (inference batch sizes), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1,25")]
    pub batches: Vec<usize>,
    /// Control steps before timing.
    #[arg(long, default_value_t = 1)]
    pub warmup: usize,
    /// Full-batch predictions timed at least.
    #[arg(long, default_value_t = 2)]
    pub min_iters: usize,
    /// Control steps timed at most once `--min-iters` predictions are in.
    #[arg(long, default_value_t = 200)]
    pub max_iters: usize,
    /// Seconds of timed control steps per measurement (after `--min-iters`).
    #[arg(long, default_value_t = 2.0)]
    pub budget_s: f64,
    /// Training steps before timing (>= 1).
    #[arg(long, default_value_t = 1)]
    pub train_warmup: u64,
    /// Training steps timed (warm-up + timed <= 50).
    #[arg(long, default_value_t = 3)]
    pub train_steps: u64,
    /// Episodes of the batched-evaluation row (lockstep vs one environment at a time),
    /// each way; 0 skips it.
    #[arg(long, default_value_t = 25)]
    pub eval_episodes: usize,
    /// Sizes the batched-evaluation row runs at, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "quick")]
    pub eval_sizes: Vec<String>,
    /// PyTorch reference: `auto` (run it when the venv has torch, else say how to install
    /// it), `off`, or `require`.
    #[arg(long, default_value = "auto")]
    pub torch: String,
    /// Python with torch (default `$SEGBENCH_VENV/bin/python`, else `.venv/bin/python`).
    #[arg(long)]
    pub python: Option<PathBuf>,
    /// Use these PyTorch results (the script's JSON) instead of running the script.
    #[arg(long)]
    pub torch_json: Option<PathBuf>,
    /// Write bench.md and bench.json here (e.g. results/reference); always printed.
    #[arg(long)]
    pub out_dir: Option<PathBuf>,
    /// Measure nothing: re-render this saved bench.json (the numbers of the run that wrote
    /// it; the targets checked by this build's rules) and print it, or write it to
    /// `--out-dir`. The measurement options must be left at their defaults.
    #[arg(long, value_name = "BENCH_JSON")]
    pub render: Option<PathBuf>,
}

impl BenchArgs {
    /// The policy bench configuration these arguments describe.
    pub fn policy_config(&self, threads: usize) -> PolicyBenchConfig {
        PolicyBenchConfig {
            task: self.task.clone(),
            demos: self.demos,
            sizes: self.sizes.clone(),
            policies: self.policies.clone(),
            batches: self.batches.clone(),
            warmup: self.warmup,
            min_iters: self.min_iters,
            max_iters: self.max_iters,
            budget_s: self.budget_s,
            train_warmup: self.train_warmup,
            train_steps: self.train_steps,
            threads,
            eval_episodes: self.eval_episodes,
            eval_sizes: self.eval_sizes.clone(),
        }
    }
}

fn require_err(note: &str) -> HarnessError {
    HarnessError::Invalid {
        what: "PyTorch reference (`--torch require`)".into(),
        value: note.to_string(),
        accepted: "a Python whose torch imports and runs the script".into(),
    }
}

/// The command line that produced this run, for the report header.
fn command_string() -> String {
    let args: Vec<String> = std::env::args().skip(1).collect();
    format!("segbench {}", args.join(" "))
}

/// Runs the benchmark; prints the Markdown report and writes it when `--out-dir` is given.
/// Fails after writing when an environment could not be benchmarked, or when `--torch
/// require` could not run the reference.
pub fn run(args: &BenchArgs, threads: usize) -> Result<(), HarnessError> {
    if let Some(saved) = &args.render {
        return render_saved(args, saved);
    }
    let (do_envs, do_policies) = match args.what.as_str() {
        "envs" => (true, false),
        "policies" => (false, true),
        "all" => (true, true),
        other => {
            return Err(HarnessError::Invalid {
                what: "bench target".into(),
                value: other.into(),
                accepted: TARGETS.into(),
            })
        }
    };
    let mode = TorchMode::parse(&args.torch)?;
    let cfg = args.policy_config(threads);
    if do_policies {
        cfg.validate()?;
    }
    let mut machine = MachineInfo::probe(threads);
    let mut envs = None;
    let mut env_failures = Vec::new();
    if do_envs && !args.env_tasks.is_empty() {
        let mut all = Vec::new();
        for id in &args.env_tasks {
            let res = segbench_envs::registry::make(id)
                .map_err(HarnessError::from)
                .and_then(|mut env| crate::bench::envs::bench_env(env.as_mut(), args.episodes));
            match res {
                Ok(mut b) => {
                    b.backend = match segbench_envs::registry::lookup(id) {
                        Ok(entry) => crate::bench::envs::backend_name(entry.backend).into(),
                        Err(_) => "python plug-in".into(),
                    };
                    all.push(b)
                }
                Err(e) => env_failures.push((id.clone(), e.to_string())),
            }
        }
        envs = Some(all);
    } else if do_envs {
        let mut backends = vec![Backend::Native];
        if cfg!(feature = "python") {
            backends.push(Backend::Python);
        }
        let mut all = Vec::new();
        for b in backends {
            let (ok, failed) = bench_envs(b, args.episodes);
            all.extend(ok);
            env_failures.extend(failed.into_iter().map(|(id, e)| (id, e.to_string())));
        }
        envs = Some(all);
    }
    let mut policies = None;
    let mut torch = TorchStatus {
        note: "not run (no policy bench)".into(),
        results: None,
        comparison: None,
    };
    if do_policies {
        // Decided before the (long) measurements, so a missing PyTorch is reported at once.
        let python = args.python.clone().unwrap_or_else(default_python);
        let plan: Result<Option<PathBuf>, String> = match (&args.torch_json, mode) {
            (Some(_), _) => Ok(None),
            (None, TorchMode::Off) => Err("not run (`--torch off`)".into()),
            (None, _) => match torch_version(&python) {
                Ok(v) => {
                    eprintln!(
                        "bench: PyTorch {v} reference after each case ({})",
                        python.display()
                    );
                    Ok(Some(python))
                }
                Err(reason) => Err(format!("not run: {reason}; {INSTALL_HINT}")),
            },
        };
        if let Err(note) = &plan {
            if mode == TorchMode::Require {
                return Err(require_err(note));
            }
            eprintln!("bench: PyTorch reference {note}");
        }
        let mut runs = Vec::new();
        let mut failure: Option<String> = None;
        let bench = bench_policies(&cfg, &mut |line| eprintln!("bench: {line}"), &mut |case| {
            // The reference of each case right after segbench's (see bench_policies).
            if let (Ok(Some(py)), None) = (&plan, &failure) {
                match run_reference(py, &torch_spec(&cfg, &[case])) {
                    Ok(r) => runs.push(r),
                    Err(e) => failure = Some(format!("failed: {e}")),
                }
            }
            Ok(())
        })?;
        let results: Result<TorchResults, String> = match (&args.torch_json, plan, failure) {
            (Some(p), _, _) => TorchResults::read(p).map_err(|e| e.to_string()),
            (None, _, Some(f)) => Err(f),
            (None, Ok(Some(_)), None) => {
                TorchResults::merge(runs).ok_or_else(|| "ran on no case".to_string())
            }
            (None, Ok(None), None) => Err("not run".into()),
            (None, Err(note), None) => Err(note),
        };
        torch = match results {
            Ok(r) => TorchStatus {
                note: format!(
                    "{} on CPU, {} thread(s), python {}",
                    r.torch_version, r.threads, r.python
                ),
                comparison: Some(compare(&bench, &r)),
                results: Some(r),
            },
            Err(note) => {
                if mode == TorchMode::Require {
                    return Err(require_err(&note));
                }
                eprintln!("bench: PyTorch reference {note}");
                TorchStatus {
                    note,
                    results: None,
                    comparison: None,
                }
            }
        };
        if let Some(c) = &torch.comparison {
            for w in &c.warnings {
                eprintln!("bench: warning: {w}");
            }
        }
        policies = Some(bench);
    }
    machine.finish();
    let report = BenchReport {
        command: command_string(),
        machine,
        envs,
        env_failures: env_failures.clone(),
        policies,
        torch,
    };
    println!("{}", render_markdown(&report));
    if let Some(dir) = &args.out_dir {
        let (md, json) = write_report(dir, &report)?;
        eprintln!("bench: wrote {} and {}", md.display(), json.display());
    }
    if !env_failures.is_empty() {
        return Err(HarnessError::Invalid {
            what: "environment bench".into(),
            value: env_failures
                .iter()
                .map(|(id, e)| format!("{id}: {e}"))
                .collect::<Vec<_>>()
                .join("; "),
            accepted: "every task benchmarked".into(),
        });
    }
    Ok(())
}

/// `--render`: the saved report re-rendered, nothing measured.
fn render_saved(args: &BenchArgs, saved: &Path) -> Result<(), HarnessError> {
    if args.what != "all" || args.torch_json.is_some() || !args.env_tasks.is_empty() {
        return Err(HarnessError::Invalid {
            what: "`bench --render` with measurement options".into(),
            value: format!(
                "WHAT {:?}{}{}",
                args.what,
                if args.torch_json.is_some() {
                    ", --torch-json"
                } else {
                    ""
                },
                if args.env_tasks.is_empty() {
                    ""
                } else {
                    ", --env-tasks"
                }
            ),
            accepted: "`--render FILE` alone, optionally with `--out-dir`".into(),
        });
    }
    let report: BenchReport = crate::results::read_result(saved)?;
    println!("{}", render_markdown(&report));
    if let Some(dir) = &args.out_dir {
        let (md, json) = write_report(dir, &report)?;
        eprintln!(
            "bench: re-rendered {} into {} and {}",
            saved.display(),
            md.display(),
            json.display()
        );
    }
    Ok(())
}
