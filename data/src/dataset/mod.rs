//! robomimic-layout HDF5 datasets of demonstrations.
//!
//! Demonstrations are stored in the layout robomimic reads and writes, so our demos open in
//! robomimic's tools and robomimic's low-dimensional datasets load here without conversion:
//!
//! ```text
//! data/                         attrs: total (int64), env_args (JSON string),
//!                                      segbench_obs_layout (JSON string, ours)
//! data/demo_N/                  attrs: num_samples (int64), model_file (optional string)
//! data/demo_N/obs/<field>       (T, len) float32, one dataset per ObsLayout field
//! data/demo_N/next_obs/<field>  (T, len) float32, the observation after each action
//! data/demo_N/actions           (T, 8)   float32  [x, y, z, qx, qy, qz, qw, gripper]
//! data/demo_N/rewards           (T,)     float32
//! data/demo_N/dones             (T,)     int64 (0/1), as robomimic writes them
//! data/demo_N/states            (T, S)   float64 simulator states (omitted when S = 0)
//! mask/train, mask/valid        fixed-length byte strings of demo names (numpy 'S')
//! ```
//!
//! Files written by robomimic/h5py use float64 for most arrays; reading converts to the
//! in-memory types (f32 observations, actions and rewards, f64 states). Such files lack our
//! `segbench_obs_layout` attribute; the layout is then inferred from the first demo's `obs`
//! keys in sorted (byte-wise) order, each `(T,)` dataset a field of length 1 and each
//! `(T, len)` dataset a field of length `len`; higher-rank datasets (images) are skipped and
//! listed in [`Dataset::skipped_obs_keys`]. A missing `next_obs` group is derived by shifting
//! `obs` one step (the last row repeated). Actions must be 8-wide: robomimic's own datasets
//! store 7-d delta OSC actions, which are a different quantity and are rejected with a
//! message saying so rather than reinterpreted here; [`crate::robomimic`] converts them (it
//! needs each step's observed pose and the controller's settings).
//!
//! Writing goes to `<path>.tmp` and is renamed into place by [`DatasetWriter::finish`], so a
//! crash never leaves a half-written file under the final name.

mod layout;
pub(crate) mod read;
mod write;

#[cfg(test)]
mod tests;

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

use segbench_core::{Action, CoreError, ObsLayout, Observation};
use sha2::{Digest, Sha256};

use crate::error::DataError;

pub use write::{train_valid_split, write_dataset, DatasetWriter};

/// Name of the `data` attribute holding the [`ObsLayout`] as JSON (segbench's addition).
pub const LAYOUT_ATTR: &str = "segbench_obs_layout";

/// Default fraction of demos in `mask/valid`.
pub const DEFAULT_VALID_FRACTION: f64 = 0.1;

/// One demonstration episode of `T` steps.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Demo {
    /// Observation before each action (`T` rows), flat in layout order.
    pub obs: Vec<Observation>,
    /// Observation after each action (`T` rows): `next_obs[t] == obs[t + 1]` for `t < T - 1`.
    pub next_obs: Vec<Observation>,
    /// The commanded absolute end-effector actions (`T`).
    pub actions: Vec<Action>,
    /// Reward after each action (`T`).
    pub rewards: Vec<f32>,
    /// Episode end flag after each action (`T`); stored as int64 0/1 like robomimic.
    pub dones: Vec<bool>,
    /// Simulator state at each observation (`T` rows of equal width; width 0 = none).
    pub states: Vec<Vec<f64>>,
    /// robosuite's MJCF model string, when the backend has one (robomimic's `model_file`).
    pub model_file: Option<String>,
}

impl Demo {
    /// Builds a demo from a rollout's `T + 1` observations (reset observation first), `T`
    /// actions, rewards and done flags, and `T` simulator states (rows may be empty).
    pub fn from_rollout(
        observations: Vec<Observation>,
        actions: Vec<Action>,
        rewards: Vec<f32>,
        dones: Vec<bool>,
        states: Vec<Vec<f64>>,
    ) -> Result<Self, DataError> {
        let t = actions.len();
        if observations.len() != t + 1 {
            return Err(CoreError::Trajectory(format!(
                "rollout has {} observations for {t} actions; expected {} (reset obs + one per step)",
                observations.len(),
                t + 1
            ))
            .into());
        }
        let next_obs = observations[1..].to_vec();
        let mut obs = observations;
        obs.truncate(t);
        let demo = Demo {
            obs,
            next_obs,
            actions,
            rewards,
            dones,
            states,
            model_file: None,
        };
        demo.check_lengths().map_err(CoreError::Trajectory)?;
        Ok(demo)
    }

    /// Number of steps `T`.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// True for a demo without steps.
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// Width of the simulator state rows (0 when there are none).
    pub fn state_dim(&self) -> usize {
        self.states.first().map_or(0, Vec::len)
    }

    /// Every per-step array has `T` rows and states have one width.
    fn check_lengths(&self) -> Result<(), String> {
        let t = self.actions.len();
        if t == 0 {
            return Err("demo has no steps".into());
        }
        for (what, n) in [
            ("obs", self.obs.len()),
            ("next_obs", self.next_obs.len()),
            ("rewards", self.rewards.len()),
            ("dones", self.dones.len()),
            ("states", self.states.len()),
        ] {
            if n != t {
                return Err(format!("`{what}` has {n} rows but `actions` has {t}"));
            }
        }
        let s = self.state_dim();
        if let Some(i) = self.states.iter().position(|r| r.len() != s) {
            return Err(format!(
                "`states` row {i} has {} values, row 0 has {s}",
                self.states[i].len()
            ));
        }
        Ok(())
    }

    /// Lengths plus observation widths against `layout`.
    fn check(&self, layout: &ObsLayout) -> Result<(), String> {
        self.check_lengths()?;
        let dim = layout.dim();
        for (what, rows) in [("obs", &self.obs), ("next_obs", &self.next_obs)] {
            if let Some(i) = rows.iter().position(|o| o.state.len() != dim) {
                return Err(format!(
                    "`{what}` row {i} has {} values but the layout has {dim}",
                    rows[i].state.len()
                ));
            }
        }
        Ok(())
    }
}

/// A whole dataset read back into memory.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    /// The file it was read from.
    pub path: PathBuf,
    /// `data.attrs["env_args"]` parsed as JSON (`Null` when the attribute is absent).
    pub env_args: serde_json::Value,
    /// Observation layout: from our attribute, or inferred (see the module docs).
    pub layout: ObsLayout,
    /// True when the layout was inferred from obs keys (a foreign file).
    pub layout_inferred: bool,
    /// Demo group names, in numeric order (`demo_2` before `demo_10`).
    pub demo_names: Vec<String>,
    /// The demos, parallel to `demo_names`.
    pub demos: Vec<Demo>,
    /// `mask/<key>` lists of demo names (robomimic filter keys such as `train`, `valid`).
    pub masks: BTreeMap<String, Vec<String>>,
    /// obs keys not loaded because they are not `(T,)` or `(T, len)` (e.g. images).
    pub skipped_obs_keys: Vec<String>,
}

impl Dataset {
    /// Total number of steps over all demos.
    pub fn total_samples(&self) -> usize {
        self.demos.iter().map(Demo::len).sum()
    }

    /// Indices into [`Dataset::demos`] of the demos named by `mask/<key>`, in mask order.
    ///
    /// Errors when the mask does not exist (listing the ones that do) or names a demo that
    /// is not in the file.
    pub fn mask_indices(&self, key: &str) -> Result<Vec<usize>, DataError> {
        let err = |message: String| DataError::dataset(&self.path, message);
        let names = self.masks.get(key).ok_or_else(|| {
            err(format!(
                "no mask `{key}`; masks: [{}]",
                self.masks.keys().cloned().collect::<Vec<_>>().join(", ")
            ))
        })?;
        names
            .iter()
            .map(|n| {
                self.demo_names
                    .iter()
                    .position(|d| d == n)
                    .ok_or_else(|| err(format!("mask `{key}` names `{n}`, which is not a demo")))
            })
            .collect()
    }

    /// Writes this dataset (same demo names and masks) to `path`, atomically.
    pub fn write(&self, path: impl AsRef<Path>) -> Result<PathBuf, DataError> {
        let mut w = DatasetWriter::create(path, &self.env_args, &self.layout)?;
        for (name, demo) in self.demo_names.iter().zip(&self.demos) {
            w.write_demo_as(name, demo)?;
        }
        if !self.masks.is_empty() {
            w.set_masks(self.masks.clone());
        }
        w.finish()
    }
}

/// SHA-256 of the file's bytes, lowercase hex (checkpoint provenance).
pub fn dataset_hash(path: impl AsRef<Path>) -> Result<String, DataError> {
    let path = path.as_ref();
    let mut f = std::fs::File::open(path).map_err(DataError::io(path))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = f.read(&mut buf).map_err(DataError::io(path))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(hex::encode(h.finalize()))
}
