//! ACT-style action chunking (Zhao et al. 2023), the paper's ACT baseline: a CVAE
//! transformer predicting chunks of `chunk_size` actions from the current observation,
//! trained with `L1 + kl_weight * KL`, run with z = 0 and exponential temporal ensembling.
//!
//! Training samples are one per frame `t`: the observation `o_t` and the chunk
//! `a_t .. a_{t+k-1}`, padded past the episode end by repeating the last action (ACT masks
//! padded steps out of the loss instead; repetition teaches "hold the final pose", the same
//! padding DP uses). Observations and encoded actions (position, rot6d, gripper) are min-max
//! normalised to `[-1, 1]` with the engine's range floors (ACT standardises with mean / std). Every random draw (weights,
//! data order, dropout, reparameterisation noise) comes from the config's seed, so training
//! is bit-identical for a given seed, data and thread count. The checkpoint is a
//! safetensors file plus a JSON sidecar with `policy = "act"`.

pub mod bench;
pub mod config;
pub mod model;
pub mod net;
pub mod policy;

pub use config::{ActConfig, ActInference, ActNetConfig};
pub use model::{train_act, ActMeta, ActModel, POLICY_NAME};
pub use net::{kl_divergence, ActNet, ActTokens};
pub use policy::ActPolicy;

use crate::api::{entry, PolicyEntry};

/// The registry line of ACT.
pub const fn registry_entry() -> PolicyEntry {
    entry::<ActModel>(
        "ACT-style CVAE transformer with action chunking and exponential temporal ensembling",
    )
    .with_bench(&bench::BENCH)
}
