//! Behaviour cloning with an MLP: the plain-regression sanity baseline, and the worked
//! example of the policy plug-in contract (README "Adding a policy"). It is written only
//! against [`crate::api`], [`crate::samples`], [`crate::common`] and the engine's layers:
//! an observation history of `n_obs_steps` frames goes through an MLP to a chunk of
//! `chunk_size` encoded actions (position, rot6d, gripper), trained with mean-squared error
//! on min-max normalised data; at run time a slot executes the first `n_action_steps`
//! actions of each chunk, then predicts again.

pub mod config;
pub mod model;
pub mod policy;

pub use config::{BcConfig, BcInference};
pub use model::{train_bc, BcMeta, BcModel, POLICY_NAME};
pub use policy::BcPolicy;

use crate::api::{entry, PolicyEntry};

/// The registry line of BC.
pub const fn registry_entry() -> PolicyEntry {
    entry::<BcModel>(
        "Behaviour cloning: an MLP regressing an action chunk from the observation history",
    )
}
