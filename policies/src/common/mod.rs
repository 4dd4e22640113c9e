//! Shared machinery of the diffusion engine and the policies built on it: the error type,
//! device and compute-thread selection, parameter storage with seeded initialisation,
//! seeded random tensors, the min-max normalizer, EMA of weights, nearest-rank percentiles, the optimizer with its
//! learning-rate schedule and gradient clipping, checkpoint I/O (typed sidecar loading included),
//! and the execution pieces batched policies share: per-environment slots, the temporal
//! ensembler and the chunk executor; and the minibatch loop pieces every trainer shares.

pub mod checkpoint;
pub mod checks;
pub mod chunk_exec;
pub mod device;
pub mod ema;
pub mod ensemble;
pub mod error;
pub mod hold;
pub mod normalizer;
pub mod optim;
pub mod params;
pub mod percentile;
pub mod quat_sign;
pub mod random;
pub mod slots;
pub mod train_loop;

pub use checkpoint::{
    load_checkpoint, load_sidecar, load_weights, read_checkpoint_meta, save_checkpoint,
    sidecar_path, CheckpointSidecar, CHECKPOINT_FORMAT,
};
pub use chunk_exec::ChunkExecutor;
pub use device::{compute_threads, device_from_name, set_compute_threads};
pub use ema::{Ema, EmaConfig};
pub use ensemble::{EnsembleWeights, TemporalEnsembler};
pub use error::{EngineError, Result};
pub use normalizer::MinMaxNormalizer;
pub use optim::{clip_grad_norm, LrSchedule, LrScheduleKind, OptimConfig, Optimizer, StepStats};
pub use params::{HostParam, Init, ParamBuilder, ParamStore};
pub use random::{dropout_keep, dropout_mask, randn, uniform_timesteps};
pub use slots::{SlotState, Slots};
