//! segbench harness library: collection, training, evaluation, sweeps, tables, plots, benches.
//!
//! The `segbench` binary is a thin clap front end over these modules; end-to-end tests in
//! `tests/` call them directly.

pub mod atomic;
pub mod error;
pub mod rollout;
pub mod stats;

pub use error::HarnessError;
pub mod bench;
pub mod collect;
pub mod eval_cmd;
pub mod machine;
pub mod plot;
pub mod progress;
pub mod regress;
pub mod robomimic_import;
pub mod sweep;
pub mod table;
pub mod tasks_cmd;
pub mod train_cmd;
