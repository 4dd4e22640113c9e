//! The benchmark report: machine description, Markdown tables and JSON, written atomically.
//!
//! Benchmark numbers mean little without the machine and its load (these machines are
//! shared), so every report carries the CPU, the toolchain, the thread count and the load
//! average before and after the run, and the command that regenerates it. The Markdown is a
//! pure function of the report struct, so tests can check its rows without timing anything.

use crate::machine::{command_output, cpu_model};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::envs::EnvBench;
use super::policies::{LatencyStats, PolicyBench};
use super::reference::Comparison;
use super::targets::{format_value, latency_checked, targets, train_target, LATENCY_TARGET};
use crate::atomic::{write_atomic, write_json_atomic};
use crate::error::HarnessError;

/// Where and under what conditions the numbers were measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MachineInfo {
    /// CPU model name (`/proc/cpuinfo`).
    pub cpu: String,
    /// Logical CPUs available to the process.
    pub nproc: usize,
    /// `rustc -V` (the toolchain on PATH at run time).
    pub rustc: String,
    /// Compute threads of segbench (and of PyTorch).
    pub threads: usize,
    /// `/proc/loadavg` 1/5/15-minute averages when the run started.
    pub load_start: String,
    /// The same when the run ended.
    pub load_end: String,
    /// `MIMALLOC_PURGE_DELAY` (`-1` keeps freed memory; the default re-faults it).
    pub mimalloc_purge_delay: Option<String>,
    /// The kernels' SIMD level and the CPU's widest (`nets::simd`): AVX-512 and AVX2 CPUs
    /// run different product kernels, so their numbers are not comparable. Empty in reports
    /// written before it was recorded.
    #[serde(default)]
    pub simd: String,
    /// `git describe --always --dirty` of the working tree, if any.
    pub commit: Option<String>,
    /// UTC time of the run start.
    pub date: String,
}

/// The 1/5/15-minute load averages, or `unknown`.
pub fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|| "unknown".into())
}

impl MachineInfo {
    /// Describes this machine now (`load_end` is filled by [`MachineInfo::finish`]).
    pub fn probe(threads: usize) -> Self {
        let cpu = cpu_model().unwrap_or_else(|| "unknown".into());
        MachineInfo {
            cpu,
            nproc: std::thread::available_parallelism().map_or(0, |n| n.get()),
            rustc: command_output("rustc", &["-V"]).unwrap_or_else(|| "unknown".into()),
            threads,
            load_start: load_average(),
            load_end: String::new(),
            mimalloc_purge_delay: std::env::var("MIMALLOC_PURGE_DELAY").ok(),
            simd: {
                use segbench_policies::nets::simd;
                format!(
                    "{:?} (CPU has {:?}; SEGBENCH_SIMD {})",
                    simd::level(),
                    simd::detected(),
                    std::env::var("SEGBENCH_SIMD").unwrap_or_else(|_| "unset".into())
                )
            },
            commit: command_output("git", &["describe", "--always", "--dirty"]),
            date: command_output("date", &["-u", "+%Y-%m-%d %H:%M UTC"])
                .unwrap_or_else(|| "unknown".into()),
        }
    }

    /// Records the load average at the end of the run.
    pub fn finish(&mut self) {
        self.load_end = load_average();
    }
}

/// Whether and how the PyTorch reference ran.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TorchStatus {
    /// One line: version and threads, or why it did not run.
    pub note: String,
    /// The script's raw results, when it ran (or was given with `--torch-json`).
    pub results: Option<super::reference::TorchResults>,
    /// The comparison, when it ran.
    pub comparison: Option<Comparison>,
}

/// A whole benchmark run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BenchReport {
    /// The command that regenerates the report.
    pub command: String,
    /// The machine.
    pub machine: MachineInfo,
    /// Environment throughput, when measured.
    pub envs: Option<Vec<EnvBench>>,
    /// Tasks whose environment bench failed, with the error.
    pub env_failures: Vec<(String, String)>,
    /// Policy measurements, when measured.
    pub policies: Option<PolicyBench>,
    /// The PyTorch reference.
    pub torch: TorchStatus,
}

fn f(v: f64) -> String {
    if !v.is_finite() {
        "-".into()
    } else if v.abs() >= 100.0 {
        format!("{v:.0}")
    } else if v.abs() >= 10.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

fn opt(v: Option<f64>) -> String {
    v.map_or("-".into(), f)
}

fn ratio_cell(v: Option<f64>, met: Option<bool>) -> String {
    match (v, met) {
        (Some(r), Some(false)) if r.is_finite() => format!("**{:.2}** (missed)", r),
        (Some(r), _) if r.is_finite() => format!("{r:.2}"),
        _ => "-".into(),
    }
}

fn stats_cells(s: &LatencyStats) -> String {
    format!(
        "{} | {} | {} | {}",
        s.n,
        f(s.mean_ms),
        f(s.p50_ms),
        f(s.p95_ms)
    )
}

/// The report as Markdown.
pub fn render_markdown(r: &BenchReport) -> String {
    let mut s = String::new();
    let m = &r.machine;
    let _ = writeln!(s, "# segbench performance benchmark\n");
    let _ = writeln!(
        s,
        "Generated by `{}` (`make bench` builds the release binary and runs the full set). \
         Benchmarks, not tests: the numbers depend on the machine and on its load.\n",
        r.command
    );
    let _ = writeln!(s, "## Machine\n");
    let _ = writeln!(s, "| | |\n|---|---|");
    let _ = writeln!(s, "| CPU | {} ({} logical CPUs) |", m.cpu, m.nproc);
    let _ = writeln!(s, "| rustc | {} |", m.rustc);
    let _ = writeln!(s, "| PyTorch | {} |", r.torch.note);
    let _ = writeln!(
        s,
        "| compute threads | {} (segbench `--threads`; PyTorch `torch.set_num_threads`) |",
        m.threads
    );
    let _ = writeln!(
        s,
        "| load average (1/5/15 min) | {} at start, {} at end |",
        m.load_start, m.load_end
    );
    let _ = writeln!(
        s,
        "| MIMALLOC_PURGE_DELAY | {} |",
        m.mimalloc_purge_delay.as_deref().unwrap_or("unset")
    );
    if !m.simd.is_empty() {
        let _ = writeln!(s, "| SIMD level of the kernels | {} |", m.simd);
    }
    let _ = writeln!(
        s,
        "| commit | {} |",
        m.commit.as_deref().unwrap_or("unknown")
    );
    let _ = writeln!(s, "| date | {} |\n", m.date);

    if let Some(envs) = &r.envs {
        let _ = writeln!(s, "## Environment control steps\n");
        let _ = writeln!(
            s,
            "Expert actions replayed, so this is `Env::step` alone (physics substeps and observation).\n"
        );
        let _ = writeln!(
            s,
            "| task | backend | steps timed | control steps/s (1 thread) | reset ms |"
        );
        let _ = writeln!(s, "|---|---|---:|---:|---:|");
        for e in envs {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {:.0} | {:.2} |",
                e.id, e.backend, e.steps, e.steps_per_s, e.reset_ms
            );
        }
        for (id, e) in &r.env_failures {
            let _ = writeln!(s, "| {id} | failed: {e} | | | |");
        }
        let _ = writeln!(s);
    }

    if let Some(p) = &r.policies {
        render_policies(&mut s, p, r.torch.comparison.as_ref());
    }
    s
}

fn render_policies(s: &mut String, p: &PolicyBench, cmp: Option<&Comparison>) {
    let c = &p.config;
    let case_cmp = |id: &str| cmp.and_then(|c| c.cases.iter().find(|k| k.id == id));
    let _ = writeln!(s, "## Policies\n");
    let _ = writeln!(
        s,
        "Trained on {} expert demos of {} ({} frames) for {} warm-up + {} timed steps; \
         inference drives `batch` environments in lockstep on real observations, {} warm-up \
         control step(s), then until {} full-batch predictions and {} s (at most {} steps). \
         Weights are not converged: the compute is the same. Ratios are segbench / PyTorch \
         of the same network (parameter counts compared), loss, AdamW and DDIM loop.\n",
        c.demos,
        p.task,
        p.demo_frames,
        c.train_warmup,
        c.train_steps,
        c.warmup,
        c.min_iters,
        c.budget_s,
        c.max_iters
    );
    let _ = writeln!(s, "### Training throughput\n");
    let _ = writeln!(
        s,
        "samples/s = timed steps x batch / seconds. Target: ratio >= {} at quick size, >= {} at paper size.\n",
        train_target("quick"),
        train_target("paper")
    );
    let _ = writeln!(
        s,
        "| policy | size | params (PyTorch) | batch | ms/step mean | p50 | samples/s | PyTorch samples/s | ratio | ratio (CPU time) |"
    );
    let _ = writeln!(s, "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    for k in &p.cases {
        let kc = case_cmp(&k.id);
        let params = match kc {
            Some(kc) if kc.params_match => format!("{} ({})", k.params, kc.torch_params),
            Some(kc) => format!("{} (**{} MISMATCH**)", k.params, kc.torch_params),
            None => k.params.to_string(),
        };
        let t = kc.and_then(|kc| kc.train.as_ref());
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            k.policy,
            k.size,
            params,
            k.train.batch,
            f(k.train.step.mean_ms),
            f(k.train.step.p50_ms),
            f(k.train.samples_per_s),
            opt(t.map(|t| t.torch_samples_per_s)),
            ratio_cell(
                t.map(|t| t.ratio),
                t.map(|t| t.ratio >= train_target(&k.size)),
            ),
            ratio_cell(t.map(|t| t.cpu_ratio), None),
        );
    }
    let _ = writeln!(s, "\n### Inference latency per control step\n");
    let _ = writeln!(
        s,
        "One control step = one `Policy::act` call for all `batch` environments. steps / mean / \
         p50 / p95 are over every timed call; `prediction` is the mean over calls in which every \
         environment predicted (DP w/o TE predicts every Ta steps) and is what PyTorch runs \
         (network + DDIM loop only, no policy bookkeeping); `network` is the policy's own \
         timing of its network part. Target: ratio <= {LATENCY_TARGET} at batch 1 for ACT and DP \
         at paper size (the other rows' ratios are reported, not checked).\n"
    );
    let _ = writeln!(
        s,
        "| policy | variant | size | batch | steps | mean ms | p50 ms | p95 ms | prediction ms | network ms | PyTorch ms | ratio | ratio (CPU time) |"
    );
    let _ = writeln!(
        s,
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    );
    for k in &p.cases {
        let kc = case_cmp(&k.id);
        for row in &k.inference {
            let ic = kc.and_then(|kc| {
                kc.inference
                    .iter()
                    .find(|i| i.variant == row.variant && i.batch == row.batch)
            });
            let met = ic.map(|i| {
                !latency_checked(&k.policy, &k.size, row.batch) || i.ratio <= LATENCY_TARGET
            });
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                k.policy,
                row.label,
                k.size,
                row.batch,
                stats_cells(&row.control_step),
                opt(row.prediction.as_ref().map(|p| p.mean_ms)),
                opt(row.network_ms),
                opt(ic.map(|i| i.torch.mean_ms)),
                ratio_cell(ic.map(|i| i.ratio), met),
                ratio_cell(ic.map(|i| i.cpu_ratio), None),
            );
        }
    }
    arithmetic_table(s, p);
    let seg: Vec<_> = p
        .cases
        .iter()
        .flat_map(|k| k.inference.iter().map(move |r| (k, r)))
        .filter(|(_, r)| r.split.is_some())
        .collect();
    if !seg.is_empty() {
        let _ = writeln!(
            s,
            "\n### SegDiff control step split (paper Tab. \"Efficiency analysis\")\n"
        );
        let _ = writeln!(
            s,
            "Means over full-batch predictions from the policy's telemetry: interpolation \
             (resampling every slot's remaining trajectory to L), DDIM inversion of the buffers, \
             DDIM sampling of `[tau_rand; tau_prior]`, the policy's total, and the `act` call \
             around it; `inverted` is the share of predicted rows that had a buffer to invert.\n"
        );
        let _ = writeln!(
            s,
            "| variant | size | batch | interp ms | inversion ms | sampling ms | total ms | act ms | inverted |"
        );
        let _ = writeln!(s, "|---|---|---:|---:|---:|---:|---:|---:|---:|");
        for (k, r) in seg {
            let sp = r.split.as_ref().expect("filtered on split");
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                r.label,
                k.size,
                r.batch,
                f(sp.interp_ms),
                f(sp.inversion_ms),
                f(sp.sampling_ms),
                f(sp.total_ms),
                opt(r.prediction.as_ref().map(|p| p.mean_ms)),
                r.inverted_fraction
                    .map_or("-".into(), |v| format!("{:.0}%", 100.0 * v)),
            );
        }
    }
    let evals: Vec<_> = p
        .cases
        .iter()
        .filter_map(|k| k.batched_eval.as_ref().map(|b| (k, b)))
        .collect();
    if !evals.is_empty() {
        let _ = writeln!(s, "\n### Batched evaluation\n");
        let _ = writeln!(
            s,
            "The same model and held-out episodes through the rollout engine with the largest \
             batch of environments in lockstep (one batched policy call per control step) and \
             with one environment at a time (target: >= 5x at quick size); `same` says every \
             episode's outcome and length matched. `bound`: the most batching could buy here, \
             the one-at-a-time run's seconds over its network products' arithmetic (`GFLOP`) at \
             this run's sgemm peak, as if a batched run did that arithmetic at the peak and \
             everything else were free; a policy whose one-at-a-time run already does its \
             arithmetic at a fifth of the peak or more cannot reach 5x. `bound w/ envs` adds \
             the batched run's environment seconds (environments step one after another on \
             one core whatever the batch). The split columns are each run's wall seconds inside \
             the policy's `act`, inside the environments' `step` / `reset`, and the rest (the \
             rollout engine's bookkeeping), batched / one at a time.\n"
        );
        let _ = writeln!(
            s,
            "| policy | size | episodes | mean steps | envs | episodes/s batched | episodes/s one at a time | speedup | GFLOP | bound | bound w/ envs | policy s | envs s | other s | same |"
        );
        let _ = writeln!(
            s,
            "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"
        );
        for (k, b) in evals {
            let bound = p
                .sgemm_peak_gflops
                .and_then(|peak| b.speedup_bound(peak))
                .map_or("-".to_string(), |x| format!("{x:.1}x"));
            let gflop = b
                .single_gflop
                .map_or("-".to_string(), |g| format!("{g:.1}"));
            let bound_envs = p
                .sgemm_peak_gflops
                .and_then(|peak| b.speedup_bound_with_envs(peak))
                .map_or("-".to_string(), |x| format!("{x:.1}x"));
            let split = |f: &dyn Fn(&super::batched_eval::RunSplit, f64) -> f64| match (
                b.batched_split,
                b.single_split,
            ) {
                (Some(x), Some(y)) => {
                    format!("{:.2} / {:.2}", f(&x, b.batched_s), f(&y, b.single_s))
                }
                _ => "-".to_string(),
            };
            let _ = writeln!(
                s,
                "| {} | {} | {} | {:.0} | {} | {:.2} | {:.2} | {:.1}x | {} | {} | {} | {} | {} | {} | {} |",
                k.policy,
                k.size,
                b.episodes,
                b.mean_steps,
                b.n_envs,
                b.batched_episodes_per_s,
                b.single_episodes_per_s,
                b.speedup,
                gflop,
                bound,
                bound_envs,
                split(&|x, _| x.policy_s),
                split(&|x, _| x.env_s),
                split(&|x, wall| x.other_s(wall)),
                if b.identical { "yes" } else { "NO" }
            );
        }
    }
    let not_inverted: Vec<String> = p
        .cases
        .iter()
        .flat_map(|k| {
            k.inference
                .iter()
                .filter(|r| r.inverted_fraction == Some(0.0))
                .map(move |r| format!("{} {} batch {}", k.id, r.variant, r.batch))
        })
        .collect();
    let _ = writeln!(s, "\n### Targets\n");
    let checks = targets(p, cmp);
    let missed: Vec<_> = checks.iter().filter(|t| !t.met).collect();
    let _ = writeln!(
        s,
        "{} of {} target checks met.",
        checks.len() - missed.len(),
        checks.len()
    );
    if cmp.is_none() {
        let _ = writeln!(s, "No PyTorch reference in this run, so no ratio checks.");
    }
    for t in missed {
        let _ = writeln!(
            s,
            "- missed: {} {} (target {})",
            t.what,
            format_value(t),
            t.target
        );
    }
    for w in cmp.map_or(&[][..], |c| &c.warnings[..]) {
        let _ = writeln!(s, "- warning: {w}");
    }
    for w in not_inverted {
        let _ = writeln!(
            s,
            "- warning: {w}: no DTE row was inverted, so that row times no inversion"
        );
    }
}

/// Writes `bench.md` and `bench.json` into `dir` atomically; returns their paths.
pub fn write_report(dir: &Path, r: &BenchReport) -> Result<(PathBuf, PathBuf), HarnessError> {
    let md = dir.join("bench.md");
    let json = dir.join("bench.json");
    write_atomic(&md, render_markdown(r).as_bytes())?;
    write_json_atomic(&json, r)?;
    Ok((md, json))
}

/// The arithmetic of each control step against the run's sgemm peak (issue 22).
fn arithmetic_table(s: &mut String, p: &PolicyBench) {
    let rows: Vec<_> = p
        .cases
        .iter()
        .flat_map(|k| k.inference.iter().map(move |r| (k, r)))
        .filter(|(_, r)| r.gflop_per_step.is_some())
        .collect();
    if rows.is_empty() {
        return;
    }
    let _ = writeln!(s, "\n### Arithmetic per control step\n");
    let peak = p.sgemm_peak_gflops;
    let _ = writeln!(
        s,
        "GFLOP of the networks' products (every Linear forward, `2 rows in out`, and the \
         attention's two products, `4 B H T S d_h`; element-wise work, a few percent, is not \
         counted) per full-batch prediction, the achieved rate over those calls (wall time of \
         the whole `act` call), and that rate against the single-thread sgemm peak measured at \
         the start of this run ({}, {n} x {n} f32 through the same gemm kernels). Target: \
         >= {share:.0}% for SegDiff, DP and ACT at paper size and batch 1.\n",
        peak.map_or("not measured".to_string(), |g| format!("{g:.1} GFLOP/s")),
        n = super::peak::SGEMM_N,
        share = 100.0 * super::targets::PEAK_SHARE_TARGET
    );
    let _ = writeln!(
        s,
        "| policy | variant | size | batch | GFLOP / step | GFLOP/s | % of sgemm peak |"
    );
    let _ = writeln!(s, "|---|---|---|---:|---:|---:|---:|");
    for (k, r) in rows {
        let rate = r.gflops.unwrap_or(f64::NAN);
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {:.1} | {} |",
            k.policy,
            r.label,
            k.size,
            r.batch,
            r.gflop_per_step.map_or("-".into(), |g| format!("{g:.3}")),
            rate,
            peak.map_or("-".into(), |pk| format!("{:.0}%", 100.0 * rate / pk)),
        );
    }
}
