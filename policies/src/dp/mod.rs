//! Diffusion Policy (Chi et al.), the paper's DP baseline: a conditional diffusion model
//! over sliding windows of `horizon` actions, executed receding-horizon either without
//! temporal ensembling (`n_action_steps` per prediction, DP w/o TE) or re-planning every
//! step with vanilla temporal ensembling (DP w/ TE).
//!
//! Training reuses [`crate::cond_model::CondModel`] (the DDPM objective of the shared engine) on the samples
//! of [`samples::build_dp_samples`]; the checkpoint is a safetensors file plus a JSON
//! sidecar with `policy = "dp"`, the resolved config, the network spec and normalizers,
//! the observation layout, the task and the dataset hash.

pub mod bench;
pub mod config;
pub mod model;
pub mod policy;
pub mod samples;

pub use config::{DpConfig, DpInference};
pub use model::{train_dp, DpMeta, DpModel, POLICY_NAME};
pub use policy::DpPolicy;
pub use samples::build_dp_samples;

use crate::api::{entry, PolicyEntry};

/// The registry line of DP.
pub const fn registry_entry() -> PolicyEntry {
    entry::<DpModel>(
        "Diffusion Policy: sliding-window action diffusion, with or without vanilla temporal ensembling",
    )
    .with_bench(&bench::BENCH)
}
