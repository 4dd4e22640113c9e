//! Chain-of-Action (CoA; Zhang et al., NeurIPS 2025, arXiv 2506.09990) for low-dimensional
//! observations: trajectory generation by backward reasoning from a keyframe. The policy
//! predicts the next keyframe action first and then the chain of actions leading back to
//! the current pose, autoregressively (continuous latent tokens fed back, stopped when the
//! chain returns to the current position), and executes it through a reverse temporal
//! ensemble with a progress guard. Segments between PerAct keyframes are the training
//! unit; multi-token prediction and a latent-consistency loss regularise the decoder.
//! Every random draw comes from the config's seed; the checkpoint is a safetensors file
//! plus a JSON sidecar with `policy = "coa"`. Facts from the authors' code are collected
//! in `shared/research/baselines.md` section 2.

pub(crate) mod batch;
pub mod bench;
pub mod config;
pub mod ensemble;
pub mod model;
pub mod net;
pub mod policy;
pub mod samples;

pub use config::{CoaConfig, CoaInference, CoaNetConfig};
pub use model::{train_coa, CoaMeta, CoaModel, POLICY_NAME};
pub use policy::CoaPolicy;

use crate::api::{entry, PolicyEntry};

/// The registry line of CoA.
pub const fn registry_entry() -> PolicyEntry {
    entry::<CoaModel>(
        "Chain-of-Action: keyframe-first autoregressive action chains with dynamic stopping \
         and a reverse temporal ensemble",
    )
    .with_bench(&bench::BENCH)
}
