//! The policy crate's integration tests as one test binary (one release link instead of one
//! per file; see harness/tests/integration/main.rs). Run one group: `cargo test --release -p
//! segbench-policies --test integration -- policy_conformance`.

mod diffusion_ddim;
mod diffusion_nets;
mod diffusion_train;
mod policy_conformance;
mod segdiff_recon;
mod segdiff_time_aware;
mod synthetic;
