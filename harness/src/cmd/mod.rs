//! The subcommands, one file each: what `segbench <command>` does, from its parsed
//! arguments to what it prints and writes. `main.rs` keeps the command line (clap) and
//! dispatches here; the library calls that sweeps and tests use ([`collect::collect`],
//! [`train::train`], [`eval::eval`], [`table::write_tables`], [`plot::plot_sweep`]) live
//! next to their command, and the machinery they share (rollouts, sweeps, the regression
//! check, benchmarks, the results layout) in the crate's other modules.

pub mod bench;
pub mod check_task;
pub mod collect;
pub mod eval;
pub mod fit;
pub mod fit_sweep;
pub mod keyposes;
pub mod paired;
pub mod plot;
pub mod policies;
pub mod regress;
pub mod replay;
pub mod report;
pub mod seal;
pub mod speed_table;
pub mod sweep;
pub mod table;
pub mod tasks;
pub mod timing_table;
pub mod train;
