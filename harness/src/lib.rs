//! segbench harness library: collection, training, evaluation, sweeps, tables, plots, benches.
//!
//! Each subcommand is one module of [`cmd`]; the `segbench` binary is a thin clap front end
//! that dispatches to them. Their shared machinery: [`rollout`] (lockstep evaluation),
//! [`sweep`] (job graph and resumable runner), [`regress`] (the CI regression check),
//! [`bench`](mod@bench) (measurements), [`results`] (the results layout and the typed
//! results files, the only way the harness reads them) and [`checkpoint`] (a trained
//! model's sidecar, read once). End-to-end tests call these modules directly.

pub mod atomic;
pub mod bench;
pub mod checkpoint;
pub mod cmd;
pub mod error;
pub mod limits;
pub mod machine;
pub mod progress;
pub mod publish;
pub mod regress;
pub mod report;
pub mod results;
pub mod rollout;
pub mod stats;
pub mod sweep;
pub mod trace;

pub use error::HarnessError;
