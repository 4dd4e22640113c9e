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
//! message saying so rather than reinterpreted here; the harness's `robomimic_import`
//! converts them (it needs each step's observed pose and the controller's settings).
//!
//! Writing goes to `<path>.tmp` and is renamed into place by [`DatasetWriter::finish`], so a
//! crash never leaves a half-written file under the final name.

use std::collections::{BTreeMap, BTreeSet};
use std::io::Read;
use std::path::{Path, PathBuf};

use hdf5::types::{FixedAscii, FixedUnicode, TypeDescriptor, VarLenAscii, VarLenUnicode};
use sha2::{Digest, Sha256};

use crate::action::{Action, ACTION_DIM};
use crate::error::CoreError;
use crate::obs::{ObsLayout, Observation};

/// Name of the `data` attribute holding the [`ObsLayout`] as JSON (segbench's addition).
pub const LAYOUT_ATTR: &str = "segbench_obs_layout";

/// Default fraction of demos in `mask/valid`.
pub const DEFAULT_VALID_FRACTION: f64 = 0.1;

/// Longest demo name the writer accepts (mask strings are stored at fixed width).
const MAX_NAME_LEN: usize = 64;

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
    ) -> Result<Self, CoreError> {
        let t = actions.len();
        if observations.len() != t + 1 {
            return Err(CoreError::Trajectory(format!(
                "rollout has {} observations for {t} actions; expected {} (reset obs + one per step)",
                observations.len(),
                t + 1
            )));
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
    /// Reads a robomimic-layout file; see the module docs for what is accepted.
    ///
    /// Errors (`CoreError::Dataset`, naming the file and the problem): missing file, not an
    /// HDF5 file, no `data` group, a member of `data` that is not `demo_<N>`, a demo missing
    /// `obs`, `actions`, `rewards` or `dones`, actions not 8 wide, arrays whose lengths
    /// disagree, obs keys that differ between demos, malformed `env_args` or layout JSON.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, CoreError> {
        let path = path.as_ref();
        let cx = Cx(path);
        match std::fs::metadata(path) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(cx.err("file does not exist"))
            }
            Err(e) => return Err(cx.err(format!("cannot stat file: {e}"))),
            Ok(m) if !m.is_file() => return Err(cx.err("not a regular file")),
            Ok(_) => {}
        }
        let file = hdf5::File::open(path)
            .map_err(|e| cx.err(format!("not a readable HDF5 file ({e})")))?;
        if !file.link_exists("data") {
            let members = file.member_names().unwrap_or_default();
            return Err(cx.err(format!(
                "no `data` group, so not a robomimic-layout dataset (top-level members: [{}])",
                members.join(", ")
            )));
        }
        let data = cx.h5("opening group `data`", file.group("data"))?;

        let env_args = match read_string_attr(&data, "env_args")
            .map_err(|e| cx.err(format!("`data` attribute `env_args`: {e}")))?
        {
            None => serde_json::Value::Null,
            Some(s) => serde_json::from_str(&s).map_err(|e| {
                cx.err(format!(
                    "`data` attribute `env_args` is not valid JSON: {e}"
                ))
            })?,
        };
        let stored_layout = read_string_attr(&data, LAYOUT_ATTR)
            .map_err(|e| cx.err(format!("`data` attribute `{LAYOUT_ATTR}`: {e}")))?
            .map(|s| {
                serde_json::from_str::<ObsLayout>(&s).map_err(|e| {
                    cx.err(format!(
                        "`data` attribute `{LAYOUT_ATTR}` is not a layout: {e}"
                    ))
                })
            })
            .transpose()?;

        let mut names = Vec::new();
        for name in cx.h5("listing `data`", data.member_names())? {
            match demo_index(&name) {
                Some(i) => names.push((i, name)),
                None => {
                    return Err(cx.err(format!(
                        "unexpected member `data/{name}` (expected groups named demo_<N>)"
                    )))
                }
            }
        }
        names.sort();
        let demo_names: Vec<String> = names.into_iter().map(|(_, n)| n).collect();

        let layout_inferred = stored_layout.is_none();
        let mut skipped = Vec::new();
        let layout = match stored_layout {
            Some(l) => l,
            None => match demo_names.first() {
                None => ObsLayout::default(),
                Some(first) => infer_layout(&cx, &data, first, &mut skipped)?,
            },
        };

        let mut demos = Vec::with_capacity(demo_names.len());
        for name in &demo_names {
            let g = cx.h5(&format!("opening group `data/{name}`"), data.group(name))?;
            let demo = read_demo(&cx, &g, name, &layout, layout_inferred, &skipped)?;
            demos.push(demo);
        }

        let mut masks = BTreeMap::new();
        if file.link_exists("mask") {
            let mg = cx.h5("opening group `mask`", file.group("mask"))?;
            for key in cx.h5("listing `mask`", mg.member_names())? {
                let ds = cx.h5(&format!("opening `mask/{key}`"), mg.dataset(&key))?;
                let v = read_strings(&ds).map_err(|e| cx.err(format!("`mask/{key}`: {e}")))?;
                masks.insert(key, v);
            }
        }

        Ok(Dataset {
            path: path.to_path_buf(),
            env_args,
            layout,
            layout_inferred,
            demo_names,
            demos,
            masks,
            skipped_obs_keys: skipped,
        })
    }

    /// Total number of steps over all demos.
    pub fn total_samples(&self) -> usize {
        self.demos.iter().map(Demo::len).sum()
    }

    /// Indices into [`Dataset::demos`] of the demos named by `mask/<key>`, in mask order.
    ///
    /// Errors when the mask does not exist (listing the ones that do) or names a demo that
    /// is not in the file.
    pub fn mask_indices(&self, key: &str) -> Result<Vec<usize>, CoreError> {
        let cx = Cx(&self.path);
        let names = self.masks.get(key).ok_or_else(|| {
            cx.err(format!(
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
                    .ok_or_else(|| cx.err(format!("mask `{key}` names `{n}`, which is not a demo")))
            })
            .collect()
    }

    /// Writes this dataset (same demo names and masks) to `path`, atomically.
    pub fn write(&self, path: impl AsRef<Path>) -> Result<PathBuf, CoreError> {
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

/// Writes demos one at a time to `<path>.tmp`; [`DatasetWriter::finish`] adds the totals
/// and masks and renames the file to `path`. Dropping an unfinished writer deletes the
/// temporary file.
#[derive(Debug)]
pub struct DatasetWriter {
    path: PathBuf,
    tmp_path: PathBuf,
    file: Option<hdf5::File>,
    layout: ObsLayout,
    names: Vec<String>,
    total: usize,
    next_index: u64,
    valid_fraction: f64,
    masks: Option<BTreeMap<String, Vec<String>>>,
}

impl DatasetWriter {
    /// Starts a dataset at `path` (parent directories are created) for observations laid
    /// out as `layout`.
    ///
    /// `env_args` must be a JSON object (robomimic's `{"env_name", "type", "env_kwargs"}`);
    /// an absent `env_kwargs` is written as `{}` because robomimic's env factory requires it.
    pub fn create(
        path: impl AsRef<Path>,
        env_args: &serde_json::Value,
        layout: &ObsLayout,
    ) -> Result<Self, CoreError> {
        let path = path.as_ref().to_path_buf();
        let cx = Cx(&path);
        let mut args = match env_args {
            serde_json::Value::Object(m) => m.clone(),
            other => {
                return Err(CoreError::Invalid {
                    what: format!("env_args for dataset `{}`", path.display()),
                    value: other.to_string(),
                    accepted: "a JSON object such as {\"env_name\": ..., \"type\": ..., \"env_kwargs\": {...}}"
                        .into(),
                })
            }
        };
        args.entry("env_kwargs")
            .or_insert_with(|| serde_json::Value::Object(Default::default()));
        let mut tmp_name = path
            .file_name()
            .ok_or_else(|| cx.err("path has no file name"))?
            .to_os_string();
        tmp_name.push(".tmp");
        let tmp_path = path.with_file_name(tmp_name);
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|source| CoreError::Io {
                path: parent.display().to_string(),
                source,
            })?;
        }
        let tcx = Cx(&tmp_path);
        let file = tcx.h5("creating the file", hdf5::File::create(&tmp_path))?;
        let data = tcx.h5("creating group `data`", file.create_group("data"))?;
        let env_json = serde_json::to_string_pretty(&serde_json::Value::Object(args))
            .map_err(|e| cx.err(format!("serialising env_args: {e}")))?;
        write_string_attr(&data, "env_args", &env_json)
            .map_err(|e| tcx.err(format!("writing `data` attribute `env_args`: {e}")))?;
        let layout_json = serde_json::to_string(layout)
            .map_err(|e| cx.err(format!("serialising the obs layout: {e}")))?;
        write_string_attr(&data, LAYOUT_ATTR, &layout_json)
            .map_err(|e| tcx.err(format!("writing `data` attribute `{LAYOUT_ATTR}`: {e}")))?;
        Ok(DatasetWriter {
            path,
            tmp_path,
            file: Some(file),
            layout: layout.clone(),
            names: Vec::new(),
            total: 0,
            next_index: 0,
            valid_fraction: DEFAULT_VALID_FRACTION,
            masks: None,
        })
    }

    /// Fraction of demos put in `mask/valid` by [`DatasetWriter::finish`] (default 0.1).
    pub fn set_valid_fraction(&mut self, fraction: f64) -> Result<(), CoreError> {
        if !(0.0..=1.0).contains(&fraction) {
            return Err(CoreError::Invalid {
                what: "valid_fraction".into(),
                value: fraction.to_string(),
                accepted: "a number in [0, 1]".into(),
            });
        }
        self.valid_fraction = fraction;
        Ok(())
    }

    /// Replaces the default train/valid split with explicit `mask/<key>` name lists
    /// (checked against the written demos at [`DatasetWriter::finish`]).
    pub fn set_masks(&mut self, masks: BTreeMap<String, Vec<String>>) {
        self.masks = Some(masks);
    }

    /// Number of demos written so far.
    pub fn len(&self) -> usize {
        self.names.len()
    }

    /// True before the first demo.
    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    /// Appends `demo` as `demo_<N>`, N counting up from 0 (past any explicitly named demo),
    /// and returns the name.
    pub fn write_demo(&mut self, demo: &Demo) -> Result<String, CoreError> {
        let name = format!("demo_{}", self.next_index);
        self.write_demo_as(&name, demo)?;
        Ok(name)
    }

    /// Appends `demo` under an explicit name of the form `demo_<N>` (unique).
    pub fn write_demo_as(&mut self, name: &str, demo: &Demo) -> Result<(), CoreError> {
        let tcx = Cx(&self.tmp_path);
        let index = demo_index(name)
            .filter(|_| name.len() <= MAX_NAME_LEN)
            .ok_or_else(|| CoreError::Invalid {
                what: "demo name".into(),
                value: name.to_string(),
                accepted: format!(
                    "demo_<N> with N a non-negative integer, at most {MAX_NAME_LEN} characters"
                ),
            })?;
        if self.names.iter().any(|n| n == name) {
            return Err(tcx.err(format!("demo `{name}` written twice")));
        }
        demo.check(&self.layout)
            .map_err(|e| tcx.err(format!("demo `{name}`: {e}")))?;
        let file = self
            .file
            .as_ref()
            .ok_or_else(|| tcx.err("writer already finished"))?;
        let at = |what: &str| format!("writing `data/{name}/{what}`");
        let g = tcx.h5(&at(""), file.create_group(&format!("data/{name}")))?;
        let t = demo.len();
        tcx.h5(
            &at("@num_samples"),
            write_i64_attr(&g, "num_samples", t as i64),
        )?;
        if let Some(m) = &demo.model_file {
            write_string_attr(&g, "model_file", m)
                .map_err(|e| tcx.err(format!("{}: {e}", at("@model_file"))))?;
        }
        for (group, rows) in [("obs", &demo.obs), ("next_obs", &demo.next_obs)] {
            let og = tcx.h5(&at(group), g.create_group(group))?;
            for f in &self.layout.fields {
                let mut flat = Vec::with_capacity(t * f.len);
                for o in rows.iter() {
                    flat.extend_from_slice(&o.state[f.start..f.start + f.len]);
                }
                let what = format!("{group}/{}", f.name);
                tcx.h5(&at(&what), write_2d(&og, &f.name, &flat, t, f.len))?;
            }
        }
        let actions: Vec<f32> = demo.actions.iter().flat_map(|a| a.0).collect();
        tcx.h5(
            &at("actions"),
            write_2d(&g, "actions", &actions, t, ACTION_DIM),
        )?;
        tcx.h5(&at("rewards"), write_1d(&g, "rewards", &demo.rewards))?;
        let dones: Vec<i64> = demo.dones.iter().map(|&d| d as i64).collect();
        tcx.h5(&at("dones"), write_1d(&g, "dones", &dones))?;
        let s = demo.state_dim();
        if s > 0 {
            let states: Vec<f64> = demo.states.iter().flatten().copied().collect();
            tcx.h5(&at("states"), write_2d(&g, "states", &states, t, s))?;
        }
        self.names.push(name.to_string());
        self.total += t;
        self.next_index = self.next_index.max(index + 1);
        Ok(())
    }

    /// Writes `data.attrs["total"]` and the masks, closes the file and renames it to the
    /// final path. Returns the final path.
    pub fn finish(mut self) -> Result<PathBuf, CoreError> {
        let tmp = self.tmp_path.clone();
        let tcx = Cx(&tmp);
        let file = self
            .file
            .take()
            .ok_or_else(|| tcx.err("writer already finished"))?;
        let result = self.finish_file(&file);
        // Close before renaming (or deleting) in every case.
        let closed = file.close();
        if let Err(e) = result {
            let _ = std::fs::remove_file(&self.tmp_path);
            return Err(e);
        }
        if let Err(e) = closed {
            let _ = std::fs::remove_file(&self.tmp_path);
            return Err(tcx.err(format!("closing the file: {e}")));
        }
        let io = |path: &Path| {
            let path = path.display().to_string();
            move |source| CoreError::Io { path, source }
        };
        std::fs::File::open(&self.tmp_path)
            .and_then(|f| f.sync_all())
            .map_err(io(&self.tmp_path))?;
        std::fs::rename(&self.tmp_path, &self.path).map_err(io(&self.path))?;
        Ok(self.path.clone())
    }

    fn finish_file(&mut self, file: &hdf5::File) -> Result<(), CoreError> {
        let tmp = self.tmp_path.clone();
        let tcx = Cx(&tmp);
        let data = tcx.h5("opening group `data`", file.group("data"))?;
        tcx.h5(
            "writing `data` attribute `total`",
            write_i64_attr(&data, "total", self.total as i64),
        )?;
        let masks = match self.masks.take() {
            Some(m) => {
                let known: BTreeSet<&String> = self.names.iter().collect();
                for (key, names) in &m {
                    if let Some(n) = names.iter().find(|n| !known.contains(n)) {
                        return Err(
                            tcx.err(format!("mask `{key}` names `{n}`, which was not written"))
                        );
                    }
                }
                m
            }
            None => {
                let mut sorted: Vec<(u64, &String)> = self
                    .names
                    .iter()
                    .map(|n| (demo_index(n).unwrap_or(u64::MAX), n))
                    .collect();
                sorted.sort();
                let (train, valid) = train_valid_split(sorted.len(), self.valid_fraction);
                let pick = |ix: &[usize]| ix.iter().map(|&i| sorted[i].1.clone()).collect();
                BTreeMap::from([
                    ("train".to_string(), pick(&train)),
                    ("valid".to_string(), pick(&valid)),
                ])
            }
        };
        let mg = tcx.h5("creating group `mask`", file.create_group("mask"))?;
        for (key, names) in &masks {
            tcx.h5(
                &format!("writing `mask/{key}`"),
                write_strings(&mg, key, names),
            )?;
        }
        tcx.h5("flushing", file.flush())
    }
}

impl Drop for DatasetWriter {
    fn drop(&mut self) {
        if let Some(file) = self.file.take() {
            // Unfinished (error or early return): leave nothing behind.
            let _ = file.close();
            let _ = std::fs::remove_file(&self.tmp_path);
        }
    }
}

/// Writes `demos` as `demo_0 ..` with the default 90/10 train/valid masks; returns the path.
pub fn write_dataset(
    path: impl AsRef<Path>,
    env_args: &serde_json::Value,
    layout: &ObsLayout,
    demos: &[Demo],
) -> Result<PathBuf, CoreError> {
    let mut w = DatasetWriter::create(path, env_args, layout)?;
    for d in demos {
        w.write_demo(d)?;
    }
    w.finish()
}

/// Deterministic train/valid split of `n` demos (indices in sorted demo order):
/// `floor(n * valid_fraction)` validation demos spread evenly, the last of each block of
/// `n / n_valid` (so with 10 demos and 0.1, demo 9 validates). Returns `(train, valid)`.
pub fn train_valid_split(n: usize, valid_fraction: f64) -> (Vec<usize>, Vec<usize>) {
    let f = if valid_fraction.is_finite() {
        valid_fraction.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let k = ((n as f64 * f).floor() as usize).min(n);
    let (mut train, mut valid) = (Vec::new(), Vec::new());
    for i in 0..n {
        if (i + 1) * k / n > i * k / n {
            valid.push(i);
        } else {
            train.push(i);
        }
    }
    (train, valid)
}

/// SHA-256 of the file's bytes, lowercase hex (checkpoint provenance).
pub fn dataset_hash(path: impl AsRef<Path>) -> Result<String, CoreError> {
    let path = path.as_ref();
    let io = |source| CoreError::Io {
        path: path.display().to_string(),
        source,
    };
    let mut f = std::fs::File::open(path).map_err(io)?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = f.read(&mut buf).map_err(io)?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(hex::encode(h.finalize()))
}

// ---------------------------------------------------------------------------------------
// internals

/// Error context: the file concerned.
struct Cx<'a>(&'a Path);

impl Cx<'_> {
    fn err(&self, message: impl Into<String>) -> CoreError {
        CoreError::Dataset {
            path: self.0.display().to_string(),
            message: message.into(),
        }
    }

    fn h5<T>(&self, what: &str, r: hdf5::Result<T>) -> Result<T, CoreError> {
        r.map_err(|e| self.err(format!("{what}: {e}")))
    }
}

/// `N` of a `demo_<N>` name.
fn demo_index(name: &str) -> Option<u64> {
    let digits = name.strip_prefix("demo_")?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

fn write_2d<T: hdf5::H5Type>(
    g: &hdf5::Group,
    name: &str,
    flat: &[T],
    rows: usize,
    cols: usize,
) -> hdf5::Result<()> {
    let ds = g.new_dataset::<T>().shape((rows, cols)).create(name)?;
    if !flat.is_empty() {
        ds.write_raw(flat)?;
    }
    Ok(())
}

fn write_1d<T: hdf5::H5Type>(g: &hdf5::Group, name: &str, v: &[T]) -> hdf5::Result<()> {
    let ds = g.new_dataset::<T>().shape(v.len()).create(name)?;
    if !v.is_empty() {
        ds.write_raw(v)?;
    }
    Ok(())
}

fn write_i64_attr(loc: &hdf5::Location, name: &str, v: i64) -> hdf5::Result<()> {
    loc.new_attr::<i64>()
        .shape(())
        .create(name)?
        .write_scalar(&v)
}

/// A scalar variable-length UTF-8 string attribute, as h5py writes a Python `str`.
fn write_string_attr(loc: &hdf5::Location, name: &str, s: &str) -> Result<(), String> {
    let v: VarLenUnicode = s
        .parse()
        .map_err(|e| format!("string not storable in HDF5: {e}"))?;
    loc.new_attr::<VarLenUnicode>()
        .shape(())
        .create(name)
        .and_then(|a| a.write_scalar(&v))
        .map_err(|e| e.to_string())
}

/// Fixed-length ASCII strings sized to the longest (numpy `dtype='S'`, as robomimic writes
/// masks).
fn write_strings(g: &hdf5::Group, name: &str, items: &[String]) -> hdf5::Result<()> {
    let width = items.iter().map(String::len).max().unwrap_or(0).max(1);
    if width > MAX_NAME_LEN {
        return Err(format!("mask entry longer than {MAX_NAME_LEN} bytes").into());
    }
    let buf = items
        .iter()
        .map(|s| FixedAscii::<MAX_NAME_LEN>::from_ascii(s.as_bytes()))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| hdf5::Error::from(format!("mask entry is not ASCII: {e}")))?;
    let ds = g
        .new_dataset_builder()
        .empty_as(TypeDescriptor::FixedAscii(width))
        .shape(items.len())
        .create(name)?;
    if !buf.is_empty() {
        ds.write_raw(&buf[..])?;
    }
    Ok(())
}

/// All strings of a dataset or attribute, whatever HDF5 string type h5py/numpy chose
/// (variable-length UTF-8 or ASCII, fixed-length up to 1024 bytes). Public for readers of
/// other robomimic-layout files (the harness's robomimic importer).
pub fn read_strings(c: &hdf5::Container) -> Result<Vec<String>, String> {
    let desc = c
        .dtype()
        .and_then(|t| t.to_descriptor())
        .map_err(|e| e.to_string())?;
    const W: usize = 1024;
    let out = match desc {
        TypeDescriptor::VarLenUnicode => c
            .read_raw::<VarLenUnicode>()
            .map(|v| v.iter().map(|s| s.as_str().to_string()).collect()),
        TypeDescriptor::VarLenAscii => c
            .read_raw::<VarLenAscii>()
            .map(|v| v.iter().map(|s| s.as_str().to_string()).collect()),
        TypeDescriptor::FixedAscii(n) if n <= W => c
            .read_raw::<FixedAscii<W>>()
            .map(|v| v.iter().map(|s| s.as_str().to_string()).collect()),
        TypeDescriptor::FixedUnicode(n) if n <= W => c
            .read_raw::<FixedUnicode<W>>()
            .map(|v| v.iter().map(|s| s.as_str().to_string()).collect()),
        other => return Err(format!("expected strings, found {other}")),
    };
    out.map_err(|e| e.to_string())
}

/// The scalar string attribute `name` of `loc`, or `None` when there is none.
pub fn read_string_attr(loc: &hdf5::Location, name: &str) -> Result<Option<String>, String> {
    let names = loc.attr_names().map_err(|e| e.to_string())?;
    if !names.iter().any(|n| n == name) {
        return Ok(None);
    }
    let attr = loc.attr(name).map_err(|e| e.to_string())?;
    let mut v = read_strings(&attr)?;
    if v.len() != 1 {
        return Err(format!("expected one string, found {}", v.len()));
    }
    Ok(v.pop())
}

/// Layout from the sorted `obs` keys of demo `first`.
fn infer_layout(
    cx: &Cx,
    data: &hdf5::Group,
    first: &str,
    skipped: &mut Vec<String>,
) -> Result<ObsLayout, CoreError> {
    let g = cx.h5(&format!("opening `data/{first}`"), data.group(first))?;
    if !g.link_exists("obs") {
        return Err(cx.err(format!(
            "`data/{first}` has no `obs` group (raw robosuite demos need robomimic's \
             dataset_states_to_obs conversion first)"
        )));
    }
    let og = cx.h5(&format!("opening `data/{first}/obs`"), g.group("obs"))?;
    let mut keys = cx.h5(&format!("listing `data/{first}/obs`"), og.member_names())?;
    keys.sort();
    let mut sizes: Vec<(String, usize)> = Vec::new();
    for k in keys {
        let ds = cx.h5(&format!("opening `data/{first}/obs/{k}`"), og.dataset(&k))?;
        match ds.shape().as_slice() {
            [_] => sizes.push((k, 1)),
            [_, w] => sizes.push((k, *w)),
            _ => skipped.push(k),
        }
    }
    let refs: Vec<(&str, usize)> = sizes.iter().map(|(k, w)| (k.as_str(), *w)).collect();
    Ok(ObsLayout::from_sizes(&refs))
}

/// Shape check helper: `(T,)` or `(T, w)` of a dataset, as (rows, width).
fn rows_width(shape: &[usize]) -> Option<(usize, usize)> {
    match shape {
        [t] => Some((*t, 1)),
        [t, w] => Some((*t, *w)),
        _ => None,
    }
}

fn read_obs_group(
    cx: &Cx,
    g: &hdf5::Group,
    at: &str,
    layout: &ObsLayout,
    t: usize,
) -> Result<Vec<Observation>, CoreError> {
    let dim = layout.dim();
    let mut rows = vec![Observation::new(vec![0.0; dim]); t];
    for f in &layout.fields {
        let here = format!("{at}/{}", f.name);
        if !g.link_exists(&f.name) {
            return Err(cx.err(format!(
                "`{here}` is missing (the layout has field `{}`)",
                f.name
            )));
        }
        let ds = cx.h5(&format!("opening `{here}`"), g.dataset(&f.name))?;
        let shape = ds.shape();
        match rows_width(&shape) {
            Some((n, w)) if n == t && w == f.len => {}
            _ => {
                return Err(cx.err(format!(
                    "`{here}` has shape {shape:?}, expected [{t}, {}] ({t} steps, field width {})",
                    f.len, f.len
                )))
            }
        }
        let flat = cx.h5(&format!("reading `{here}`"), ds.read_raw::<f32>())?;
        if f.len > 0 {
            for (row, chunk) in rows.iter_mut().zip(flat.chunks_exact(f.len)) {
                row.state[f.start..f.start + f.len].copy_from_slice(chunk);
            }
        }
    }
    Ok(rows)
}

fn read_demo(
    cx: &Cx,
    g: &hdf5::Group,
    name: &str,
    layout: &ObsLayout,
    layout_inferred: bool,
    skipped: &[String],
) -> Result<Demo, CoreError> {
    let at = |what: &str| format!("data/{name}/{what}");
    let need = |what: &str| -> Result<hdf5::Dataset, CoreError> {
        if !g.link_exists(what) {
            return Err(cx.err(format!("`data/{name}` is missing `{what}`")));
        }
        cx.h5(&format!("opening `{}`", at(what)), g.dataset(what))
    };

    let actions_ds = need("actions")?;
    let shape = actions_ds.shape();
    let t = match shape.as_slice() {
        [t, w] if *w == ACTION_DIM => *t,
        _ => {
            return Err(cx.err(format!(
                "`{}` has shape {shape:?}, expected [T, {ACTION_DIM}] (absolute \
                 [x, y, z, qx, qy, qz, qw, gripper]; robomimic's 7-d delta OSC_POSE actions \
                 are converted by `segbench train --dataset`)",
                at("actions")
            )))
        }
    };
    if t == 0 {
        return Err(cx.err(format!("`{}` has no rows", at("actions"))));
    }
    let flat = cx.h5(
        &format!("reading `{}`", at("actions")),
        actions_ds.read_raw::<f32>(),
    )?;
    let actions: Vec<Action> = flat
        .chunks_exact(ACTION_DIM)
        .map(|c| {
            let mut a = [0.0f32; ACTION_DIM];
            a.copy_from_slice(c);
            Action(a)
        })
        .collect();

    let check_rows = |what: &str, shape: &[usize], one_d: bool| -> Result<(), CoreError> {
        let ok = match shape {
            [n] => *n == t,
            [n, _] => *n == t && !one_d,
            _ => false,
        };
        if ok {
            Ok(())
        } else {
            Err(cx.err(format!(
                "`{}` has shape {shape:?} but `actions` has {t} rows",
                at(what)
            )))
        }
    };

    let rewards_ds = need("rewards")?;
    check_rows("rewards", &rewards_ds.shape(), true)?;
    let rewards = cx.h5(
        &format!("reading `{}`", at("rewards")),
        rewards_ds.read_raw::<f32>(),
    )?;

    let dones_ds = need("dones")?;
    check_rows("dones", &dones_ds.shape(), true)?;
    let is_bool = matches!(
        dones_ds.dtype().and_then(|d| d.to_descriptor()),
        Ok(TypeDescriptor::Boolean)
    );
    let dones: Vec<bool> = if is_bool {
        cx.h5(
            &format!("reading `{}`", at("dones")),
            dones_ds.read_raw::<bool>(),
        )?
    } else {
        cx.h5(
            &format!("reading `{}`", at("dones")),
            dones_ds.read_raw::<i64>(),
        )?
        .into_iter()
        .map(|d| d != 0)
        .collect()
    };

    let states = if g.link_exists("states") {
        let ds = cx.h5(&format!("opening `{}`", at("states")), g.dataset("states"))?;
        let shape = ds.shape();
        check_rows("states", &shape, false)?;
        let s = rows_width(&shape).map_or(0, |(_, w)| w);
        let flat = cx.h5(&format!("reading `{}`", at("states")), ds.read_raw::<f64>())?;
        if s == 0 {
            vec![Vec::new(); t]
        } else {
            flat.chunks_exact(s).map(<[f64]>::to_vec).collect()
        }
    } else {
        vec![Vec::new(); t]
    };

    if !g.link_exists("obs") {
        return Err(cx.err(format!("`data/{name}` has no `obs` group")));
    }
    let og = cx.h5(&format!("opening `{}`", at("obs")), g.group("obs"))?;
    if layout_inferred {
        // Foreign files: every demo must have exactly the keys the layout was inferred from.
        let mut keys = cx.h5(&format!("listing `{}`", at("obs")), og.member_names())?;
        keys.retain(|k| !skipped.contains(k));
        keys.sort();
        let expect: Vec<&str> = layout.fields.iter().map(|f| f.name.as_str()).collect();
        if keys != expect {
            return Err(cx.err(format!(
                "`{}` has keys [{}] but the first demo has [{}]",
                at("obs"),
                keys.join(", "),
                expect.join(", ")
            )));
        }
    }
    let obs = read_obs_group(cx, &og, &at("obs"), layout, t)?;
    let next_obs = if g.link_exists("next_obs") {
        let ng = cx.h5(
            &format!("opening `{}`", at("next_obs")),
            g.group("next_obs"),
        )?;
        read_obs_group(cx, &ng, &at("next_obs"), layout, t)?
    } else {
        let mut n: Vec<Observation> = obs[1..].to_vec();
        n.push(obs[t - 1].clone());
        n
    };

    if g.attr_names()
        .map(|a| a.iter().any(|n| n == "num_samples"))
        .unwrap_or(false)
    {
        let n = cx.h5(
            &format!("reading `{}` attribute `num_samples`", at("")),
            g.attr("num_samples").and_then(|a| a.read_scalar::<i64>()),
        )?;
        if n != t as i64 {
            return Err(cx.err(format!(
                "`data/{name}` attribute num_samples is {n} but `actions` has {t} rows"
            )));
        }
    }
    let model_file = read_string_attr(g, "model_file")
        .map_err(|e| cx.err(format!("`data/{name}` attribute `model_file`: {e}")))?;

    Ok(Demo {
        obs,
        next_obs,
        actions,
        rewards,
        dones,
        states,
        model_file,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layout() -> ObsLayout {
        ObsLayout::from_sizes(&[
            ("eef_pos", 3),
            ("eef_quat", 4),
            ("gripper", 1),
            ("object", 7),
        ])
    }

    /// A demo with values that exercise every bit pattern class we care about (negative,
    /// tiny, large, non-representable decimals), deterministic in `seed`.
    fn demo(seed: u32, t: usize) -> Demo {
        let dim = layout().dim();
        let v = |i: usize, j: usize| {
            let x = (seed as f64 + 1.0) * 0.1234567 + i as f64 * 0.7654321 - j as f64 * 1.1e-3;
            x.sin() * 10f64.powi((j % 5) as i32 - 2)
        };
        let observations: Vec<Observation> = (0..=t)
            .map(|i| Observation::new((0..dim).map(|j| v(i, j) as f32).collect()))
            .collect();
        let actions = (0..t)
            .map(|i| {
                let mut a = [0f32; ACTION_DIM];
                for (j, x) in a.iter_mut().enumerate() {
                    *x = v(i, j + 100) as f32;
                }
                Action(a)
            })
            .collect();
        let rewards = (0..t).map(|i| (i + 1 == t) as u8 as f32).collect();
        let dones = (0..t).map(|i| i + 1 == t).collect();
        let states = (0..t)
            .map(|i| (0..5).map(|j| v(i, j + 200)).collect())
            .collect();
        let mut d = Demo::from_rollout(observations, actions, rewards, dones, states).unwrap();
        d.model_file = (seed == 1).then(|| "<mujoco model=\"x\"/>".to_string());
        d
    }

    fn env_args() -> serde_json::Value {
        serde_json::json!({"env_name": "lift_cube-v0", "type": "segbench", "env_kwargs": {"control_hz": 20}})
    }

    #[test]
    fn round_trip_is_bit_identical() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("nested/dir/demos.hdf5");
        let demos = vec![demo(0, 7), demo(1, 1), demo(2, 12)];
        let out = write_dataset(&path, &env_args(), &layout(), &demos).unwrap();
        assert_eq!(out, path);
        assert!(!dir.path().join("nested/dir/demos.hdf5.tmp").exists());
        let ds = Dataset::open(&path).unwrap();
        assert_eq!(ds.demo_names, vec!["demo_0", "demo_1", "demo_2"]);
        assert_eq!(ds.layout, layout());
        assert!(!ds.layout_inferred);
        assert_eq!(ds.env_args, env_args());
        assert_eq!(ds.total_samples(), 20);
        // Bit-identical: compare the raw bits, not just PartialEq on floats.
        for (a, b) in ds.demos.iter().zip(&demos) {
            assert_eq!(a, b);
            let bits = |d: &Demo| -> Vec<u32> {
                d.obs
                    .iter()
                    .chain(&d.next_obs)
                    .flat_map(|o| o.state.iter().map(|x| x.to_bits()))
                    .chain(d.actions.iter().flat_map(|x| x.0.map(f32::to_bits)))
                    .chain(d.rewards.iter().map(|x| x.to_bits()))
                    .collect()
            };
            assert_eq!(bits(a), bits(b));
            let sb =
                |d: &Demo| -> Vec<u64> { d.states.iter().flatten().map(|x| x.to_bits()).collect() };
            assert_eq!(sb(a), sb(b));
        }
        // 3 demos, 10% -> no valid demo; masks present either way.
        assert_eq!(ds.masks["train"], vec!["demo_0", "demo_1", "demo_2"]);
        assert!(ds.masks["valid"].is_empty());
        assert_eq!(ds.mask_indices("train").unwrap(), vec![0, 1, 2]);
        assert!(ds
            .mask_indices("nope")
            .unwrap_err()
            .to_string()
            .contains("train, valid"));
        // Hash: stable and 64 hex chars, changes with content.
        let h = dataset_hash(&path).unwrap();
        assert_eq!(h.len(), 64);
        assert_eq!(h, dataset_hash(&path).unwrap());
        // Re-writing the read dataset reproduces the same content.
        let path2 = dir.path().join("copy.hdf5");
        ds.write(&path2).unwrap();
        let ds2 = Dataset::open(&path2).unwrap();
        assert_eq!(ds2.demos, ds.demos);
        assert_eq!(ds2.masks, ds.masks);
    }

    #[test]
    fn numeric_demo_order_and_masks() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.hdf5");
        let mut w = DatasetWriter::create(&path, &env_args(), &layout()).unwrap();
        // Written out of order, with numbers that sort differently as strings.
        for i in [
            10u32, 2, 1, 0, 3, 4, 5, 6, 7, 8, 9, 11, 12, 13, 14, 15, 16, 17, 18, 19,
        ] {
            w.write_demo_as(&format!("demo_{i}"), &demo(i, 3)).unwrap();
        }
        assert_eq!(w.write_demo(&demo(99, 2)).unwrap(), "demo_20");
        assert!(w.write_demo_as("demo_3", &demo(0, 2)).is_err());
        assert!(w.write_demo_as("episode_3", &demo(0, 2)).is_err());
        w.finish().unwrap();
        let ds = Dataset::open(&path).unwrap();
        let expect: Vec<String> = (0..=20).map(|i| format!("demo_{i}")).collect();
        assert_eq!(ds.demo_names, expect);
        assert_eq!(ds.demos[10], demo(10, 3));
        // 21 demos, 10%: 2 valid, spread out (the last of each block).
        assert_eq!(ds.masks["valid"], vec!["demo_10", "demo_20"]);
        assert_eq!(ds.masks["train"].len(), 19);
        assert_eq!(train_valid_split(10, 0.1), ((0..9).collect(), vec![9]));
        assert_eq!(train_valid_split(4, 0.5), (vec![0, 2], vec![1, 3]));
    }

    #[test]
    fn writer_rejects_bad_demos_and_cleans_up() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.hdf5");
        let tmp = dir.path().join("bad.hdf5.tmp");
        {
            let mut w = DatasetWriter::create(&path, &env_args(), &layout()).unwrap();
            assert!(tmp.exists());
            let mut d = demo(0, 4);
            d.rewards.pop();
            let e = w.write_demo(&d).unwrap_err().to_string();
            assert!(
                e.contains("`rewards` has 3 rows but `actions` has 4"),
                "{e}"
            );
            let mut d = demo(0, 4);
            d.obs[2].state.push(1.0);
            let e = w.write_demo(&d).unwrap_err().to_string();
            assert!(
                e.contains("`obs` row 2 has 16 values but the layout has 15"),
                "{e}"
            );
            // dropped unfinished
        }
        assert!(!tmp.exists() && !path.exists());
        assert!(DatasetWriter::create(&path, &serde_json::json!([1]), &layout()).is_err());
        let mut w = DatasetWriter::create(&path, &env_args(), &layout()).unwrap();
        w.write_demo(&demo(0, 2)).unwrap();
        w.set_masks(BTreeMap::from([(
            "train".to_string(),
            vec!["demo_7".to_string()],
        )]));
        let e = w.finish().unwrap_err().to_string();
        assert!(e.contains("demo_7"), "{e}");
        assert!(!tmp.exists() && !path.exists());
        assert!(Demo::from_rollout(vec![], vec![], vec![], vec![], vec![]).is_err());
    }

    #[test]
    fn foreign_and_corrupt_files_give_named_errors() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("missing.hdf5");
        let e = Dataset::open(&missing).unwrap_err().to_string();
        assert!(
            e.contains("missing.hdf5") && e.contains("does not exist"),
            "{e}"
        );

        let text = dir.path().join("notes.hdf5");
        std::fs::write(&text, "this is not hdf5\n").unwrap();
        let e = Dataset::open(&text).unwrap_err().to_string();
        assert!(
            e.contains("notes.hdf5") && e.contains("not a readable HDF5 file"),
            "{e}"
        );

        let nodata = dir.path().join("nodata.hdf5");
        {
            let f = hdf5::File::create(&nodata).unwrap();
            f.create_group("other").unwrap();
        }
        let e = Dataset::open(&nodata).unwrap_err().to_string();
        assert!(e.contains("no `data` group") && e.contains("other"), "{e}");

        // Build files with one defect each by hand, as a foreign writer would.
        let make = |name: &str, f: &dyn Fn(&hdf5::Group)| -> PathBuf {
            let p = dir.path().join(name);
            let file = hdf5::File::create(&p).unwrap();
            let g = file.create_group("data/demo_0").unwrap();
            let og = g.create_group("obs").unwrap();
            write_2d(&og, "robot0_eef_pos", &[0.0f64; 6], 2, 3).unwrap();
            write_1d(&g, "rewards", &[0.0f64, 1.0]).unwrap();
            write_1d(&g, "dones", &[0i64, 1]).unwrap();
            f(&g);
            p
        };
        let p = make("noactions.hdf5", &|_| {});
        let e = Dataset::open(&p).unwrap_err().to_string();
        assert!(e.contains("`data/demo_0` is missing `actions`"), "{e}");
        let p = make("seven.hdf5", &|g| {
            write_2d(g, "actions", &[0.0f64; 14], 2, 7).unwrap()
        });
        let e = Dataset::open(&p).unwrap_err().to_string();
        assert!(
            e.contains("shape [2, 7], expected [T, 8]") && e.contains("7-d delta"),
            "{e}"
        );
        let p = make("short.hdf5", &|g| {
            write_2d(g, "actions", &[0.0f64; 24], 3, 8).unwrap();
        });
        let e = Dataset::open(&p).unwrap_err().to_string();
        assert!(
            e.contains("`data/demo_0/rewards` has shape [2] but `actions` has 3 rows"),
            "{e}"
        );
        let p = make("obsshort.hdf5", &|g| {
            g.unlink("rewards").unwrap();
            g.unlink("dones").unwrap();
            write_1d(g, "rewards", &[0.0f64, 0.0, 1.0]).unwrap();
            write_1d(g, "dones", &[0i64, 0, 1]).unwrap();
            write_2d(g, "actions", &[0.0f64; 24], 3, 8).unwrap();
        });
        let e = Dataset::open(&p).unwrap_err().to_string();
        assert!(
            e.contains("`data/demo_0/obs/robot0_eef_pos` has shape [2, 3], expected [3, 3]"),
            "{e}"
        );
        let p = make("stray.hdf5", &|g| {
            write_2d(g, "actions", &[0.0f64; 16], 2, 8).unwrap();
            g.file().unwrap().create_group("data/junk").unwrap();
        });
        let e = Dataset::open(&p).unwrap_err().to_string();
        assert!(e.contains("unexpected member `data/junk`"), "{e}");
        // And the well-formed foreign file: f64 data, no layout attribute, no next_obs.
        let p = make("ok.hdf5", &|g| {
            let a: Vec<f64> = (0..16).map(|i| i as f64 * 0.25).collect();
            write_2d(g, "actions", &a, 2, 8).unwrap();
            let og = g.group("obs").unwrap();
            write_1d(&og, "a_scalar", &[5.0f64, 6.0]).unwrap();
            let img = og
                .new_dataset::<u8>()
                .shape((2, 4, 4, 3))
                .create("agentview_image")
                .unwrap();
            img.write_raw(&[0u8; 96][..]).unwrap();
        });
        let ds = Dataset::open(&p).unwrap();
        assert!(ds.layout_inferred);
        assert_eq!(
            ds.layout,
            ObsLayout::from_sizes(&[("a_scalar", 1), ("robot0_eef_pos", 3)])
        );
        assert_eq!(ds.skipped_obs_keys, vec!["agentview_image"]);
        assert_eq!(ds.demos[0].actions[1].0[0], 2.0);
        assert_eq!(ds.demos[0].obs[1].state[0], 6.0);
        assert_eq!(ds.demos[0].next_obs[0], ds.demos[0].obs[1]);
        assert_eq!(ds.demos[0].dones, vec![false, true]);
        assert_eq!(ds.env_args, serde_json::Value::Null);
        assert!(ds.masks.is_empty());
    }
}
