//! `segbench bench`: throughput and latency measurements (benchmarks, never tests).
//!
//! [`envs`] times `Env::step` of every task (native, and robosuite through pyo3 when built
//! with the `python` feature); [`policies`] times training and per-control-step inference
//! of SegDiff, DP and ACT at the registry's network sizes on real observations;
//! [`batched_eval`] compares an evaluation with environments in lockstep against one at a
//! time; [`peak`] measures the sgemm peak the arithmetic rows compare against;
//! [`reference`](mod@reference) hands the same networks to the PyTorch script and computes
//! segbench / PyTorch ratios; [`targets`] checks the run against issue 22's targets; [`report`] writes the Markdown and JSON report with the
//! machine it ran on. The subcommand is [`crate::cmd::bench`].

pub mod batched_eval;
pub mod envs;
pub mod peak;
pub mod policies;
pub mod reference;
pub mod report;
pub mod targets;

pub use envs::{bench_env, bench_envs, EnvBench};
