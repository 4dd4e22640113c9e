//! The performance targets `segbench bench` checks (issue 22), computed from one run's
//! numbers: training throughput against PyTorch (>= 1.5x at quick size, >= 1.2x at paper
//! size), paper-size batch-1 latency of ACT and DP against PyTorch (<= 0.6x), paper-size
//! batch-1 arithmetic rate of
//! SegDiff, DP and ACT against the run's own sgemm peak (>= 85%), and the batched evaluation's
//! speed-up over one environment at a time at quick size (>= 5x). The ratio checks need the
//! PyTorch reference; the other two do not.

use serde::{Deserialize, Serialize};

use super::policies::PolicyBench;
use super::reference::Comparison;

/// Target of the latency ratio (segbench / PyTorch) at batch 1, paper size, for the policies
/// in [`LATENCY_POLICIES`] (issue 22: "ACT / DP batch-1 ratios <= 0.6x PyTorch").
pub const LATENCY_TARGET: f64 = 0.6;
/// Policies the latency target names (the other rows' ratios are reported, not checked).
pub const LATENCY_POLICIES: [&str; 2] = ["act", "dp"];

/// Whether a latency row of `policy` at `size` and `batch` is checked against
/// [`LATENCY_TARGET`].
pub fn latency_checked(policy: &str, size: &str, batch: usize) -> bool {
    batch == 1 && size == "paper" && LATENCY_POLICIES.contains(&policy)
}
/// Target of the training-throughput ratio (segbench / PyTorch) at quick size.
pub const TRAIN_TARGET_QUICK: f64 = 1.5;
/// The same at paper size.
pub const TRAIN_TARGET_PAPER: f64 = 1.2;
/// Share of the run's single-thread sgemm peak a paper-size batch-1 control step must reach.
pub const PEAK_SHARE_TARGET: f64 = 0.85;
/// Policies the arithmetic target names (CoA's rows are reported, not checked).
pub const PEAK_SHARE_POLICIES: [&str; 3] = ["segdiff", "dp", "act"];
/// Episodes/s speed-up of lockstep evaluation over one environment at a time, quick size.
pub const BATCHED_EVAL_TARGET: f64 = 5.0;

/// The training-throughput target of a network size.
pub fn train_target(size: &str) -> f64 {
    if size == "paper" {
        TRAIN_TARGET_PAPER
    } else {
        TRAIN_TARGET_QUICK
    }
}

/// One target check: what, the measured value, and whether it is met.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetCheck {
    /// Row description.
    pub what: String,
    /// The measured value: a segbench / PyTorch ratio, a share of the sgemm peak (0-1) or a
    /// speed-up factor, as `what` says.
    pub value: f64,
    /// The target, as text (`<= 0.6`, `>= 1.5`, `>= 85%`).
    pub target: String,
    /// Whether it is met.
    pub met: bool,
}

/// Every check this run's numbers allow (`cmp`: the PyTorch comparison, when it ran).
pub fn targets(bench: &PolicyBench, cmp: Option<&Comparison>) -> Vec<TargetCheck> {
    let mut out = Vec::new();
    for case in cmp.map_or(&[][..], |c| &c.cases[..]) {
        let (policy, size) = bench
            .cases
            .iter()
            .find(|k| k.id == case.id)
            .map_or(("", "quick"), |k| (k.policy.as_str(), k.size.as_str()));
        if let Some(t) = &case.train {
            let want = train_target(size);
            out.push(TargetCheck {
                what: format!("{} training samples/s ratio", case.id),
                value: t.ratio,
                target: format!(">= {want}"),
                met: t.ratio >= want,
            });
        }
        for r in case
            .inference
            .iter()
            .filter(|r| latency_checked(policy, size, r.batch))
        {
            out.push(TargetCheck {
                what: format!("{} {} latency ratio at batch 1", case.id, r.variant),
                value: r.ratio,
                target: format!("<= {LATENCY_TARGET}"),
                met: r.ratio <= LATENCY_TARGET,
            });
        }
    }
    if let Some(peak) = bench.sgemm_peak_gflops.filter(|p| *p > 0.0) {
        for k in bench
            .cases
            .iter()
            .filter(|k| k.size == "paper" && PEAK_SHARE_POLICIES.contains(&k.policy.as_str()))
        {
            for r in k.inference.iter().filter(|r| r.batch == 1) {
                if let Some(rate) = r.gflops {
                    let share = rate / peak;
                    out.push(TargetCheck {
                        what: format!("{} {} share of the sgemm peak at batch 1", k.id, r.variant),
                        value: share,
                        target: format!(">= {:.0}%", 100.0 * PEAK_SHARE_TARGET),
                        met: share >= PEAK_SHARE_TARGET,
                    });
                }
            }
        }
    }
    for k in bench.cases.iter().filter(|k| k.size == "quick") {
        if let Some(b) = &k.batched_eval {
            let peak = bench.sgemm_peak_gflops;
            let bound = peak
                .and_then(|peak| b.speedup_bound(peak))
                .map_or(String::new(), |x| format!(", arithmetic bound {x:.1}x"));
            let bound_envs = peak
                .and_then(|peak| b.speedup_bound_with_envs(peak))
                .map_or(String::new(), |x| {
                    format!(", {x:.1}x with the environments' time")
                });
            out.push(TargetCheck {
                what: format!(
                    "{} batched evaluation speed-up ({} envs{bound}{bound_envs})",
                    k.id, b.n_envs
                ),
                value: b.speedup,
                target: format!(">= {BATCHED_EVAL_TARGET}x"),
                met: b.speedup >= BATCHED_EVAL_TARGET,
            });
        }
    }
    out
}

/// How a check's value reads in the report.
pub fn format_value(t: &TargetCheck) -> String {
    if t.target.ends_with('%') {
        format!("{:.0}%", 100.0 * t.value)
    } else if t.target.ends_with('x') {
        format!("{:.1}x", t.value)
    } else {
        format!("{:.2}", t.value)
    }
}
