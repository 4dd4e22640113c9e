//! segbench-policies: diffusion engine, the policy plug-in contract ([`api`], [`samples`],
//! [`registry`]), SegDiff, Diffusion Policy, ACT-style chunking and plain behaviour cloning.
//!
//! The diffusion engine is generic over "a batch of action trajectories `(B, T, D)`
//! conditioned on a flat condition vector `(B, C)`":
//!
//! - [`diffusion`]: the DDPM noise schedule ([`diffusion::NoiseSchedule`]), deterministic
//!   DDIM sampling and DDIM inversion ([`diffusion::Ddim`]) driven by any noise-prediction
//!   closure, and the DDPM training loop ([`diffusion::DiffusionTrainer`]).
//! - [`nets`]: noise networks (an MLP for CI scale, diffusion_policy's
//!   TransformerForDiffusion shape for paper scale) chosen by a serde [`nets::NetConfig`].
//! - [`common`]: parameters with seeded initialisation, min-max normalizer, EMA, AdamW with
//!   warmup + cosine learning rate and gradient clipping, atomic safetensors checkpoints
//!   with a JSON sidecar, compute-thread control, and the engine's error type.
//!
//! Everything takes a [`candle_core::Device`]; the CPU is the default backend and the
//! `cuda` cargo feature switches candle's CUDA backend on without code changes
//! ([`common::device_from_name`]). Call [`common::set_compute_threads`] once at process
//! start, before any tensor work (the project default is one thread).

pub mod common;
pub mod diffusion;
pub mod nets;

pub use common::error::{EngineError, Result};
pub use common::{device_from_name, set_compute_threads};
pub mod act;
pub mod api;
pub mod bc;
pub mod coa;
pub mod codec;
pub mod cond_model;
pub mod dp;
pub mod fit;
pub mod registry;
pub mod samples;
pub mod segdiff;
