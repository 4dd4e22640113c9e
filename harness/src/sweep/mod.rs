//! Sweeps: a TOML grid of tasks x demo counts x training seeds x variants, expanded into a
//! content-addressed job graph (collect -> train -> eval) and run resumably, optionally as one
//! shard of several. The pieces: [`config`] parses and validates the sweep file,
//! [`variants`] expands its rows, [`keys`] hashes what determines each job's output,
//! [`graph`] builds the jobs (so inference-only variants share one trained model),
//! [`narrow`] keeps some of its cells (`--seeds`, `--tasks`, `--demos`, `--variant`),
//! [`requirements`] checks each training's policy against its task's observation fields,
//! [`shard`] splits them deterministically across machines, [`status`] reads which are
//! finished, [`shard_state`] records what happened to each shard's process (`--status`),
//! [`slurm`] submits the shards as a Slurm array with a dependent collate job, [`jobs`] runs one of each kind, [`time_left`] estimates the rest, and [`run`]
//! executes a shard, skipping finished jobs and writing every result atomically.

pub mod config;
pub mod graph;
pub mod jobs;
pub mod keys;
pub mod narrow;
pub mod requirements;
pub mod run;
pub mod shard;
pub mod shard_state;
pub mod slurm;
pub mod status;
pub mod time_left;
pub mod variants;
pub mod workers;

pub use config::{SweepConfig, VariantSpec};
pub use graph::{expand, load_sweep, CollectNode, EvalNode, JobGraph, TrainNode};
pub use narrow::Narrowing;
pub use run::{run_sweep, JobFailure, RunOptions, RunSummary};
pub use shard::Shard;
pub use status::Status;
pub use variants::Variant;
