//! segbench-data: demonstration datasets on disk, and the only crate that links libhdf5.
//!
//! [`dataset`] reads and writes the robomimic HDF5 layout (`data/demo_N/{obs, next_obs,
//! actions, rewards, dones, states}`, `env_args`, train/valid masks) that `segbench collect`
//! writes and `segbench train` reads, inferring the observation layout of foreign files;
//! [`robomimic`] converts real robomimic low-dim files (7-d OSC_POSE commands) into that
//! format on load. Both read through one HDF5 layer (`h5`), so attribute, string, mask and
//! observation reading exist once; every file the writer makes carries a SHA-256 in its
//! user block that readers check before parsing ([`seal`]); errors are [`DataError`]s naming the file. The in-memory
//! types (Action, Observation, ObsLayout) come from `segbench-core`.

pub mod contain;
pub mod dataset;
pub mod error;
mod h5;
pub mod robomimic;
pub mod seal;
mod transfer;

pub use dataset::{dataset_hash, write_dataset, Dataset, DatasetWriter, Demo};
pub use error::DataError;
