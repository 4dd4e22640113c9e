//! segbench-core: the plain types and traits every other crate speaks.
//!
//! Nothing here knows about physics, machine learning or Python. It holds the boundary
//! types (an 8-d absolute end-effector [`Action`], a flat [`Observation`] with a named
//! [`ObsLayout`]), the [`Env`] / [`Expert`] traits environments implement, the episode
//! records the harness stores and the trajectory math SegDiff is built on (keyposes,
//! segmentation, resampling to a fixed length, RMSE). Its only file I/O is the writers' shared
//! rules ([`files`]: atomic replace; [`temp_names`]: temporaries private to a process, and
//! the removal of killed writers' ones); datasets on disk (HDF5) are `segbench-data`'s, so
//! this crate links no native library.

pub mod action;
pub mod env;
pub mod error;
pub mod files;
pub mod obs;
pub mod policy;
pub mod record;
pub mod rotation;
pub mod temp_names;
pub mod traj;

pub use action::{Action, ACTION_DIM};
pub use env::{Env, EnvSpec, Expert, Step};
pub use error::{CoreError, EnvError};
pub use obs::{ObsField, ObsLayout, Observation};
pub use policy::{ObsHistory, PlannedTrajectory, Policy, PolicyError, Telemetry};
pub use record::EpisodeRecord;
