//! Writing a dataset: [`DatasetWriter`] streams demos to `<path>.tmp-<host>-<pid>`, seals it
//! with a checksum in its user block (`crate::seal`) and renames the file into place when
//! finished; [`write_dataset`] writes a list of demos in one call with the
//! default train/valid masks of [`train_valid_split`].

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use segbench_core::{ObsLayout, ACTION_DIM};

use super::{Demo, DEFAULT_VALID_FRACTION, LAYOUT_ATTR};
use crate::error::DataError;
use crate::h5::{
    demo_index, write_1d, write_2d, write_i64_attr, write_string_attr, write_strings, MAX_NAME_LEN,
};

/// Writes demos one at a time to `<path>.tmp-<host>-<pid>`; [`DatasetWriter::finish`] adds the totals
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
    flat_key: Option<String>,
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
    ) -> Result<Self, DataError> {
        let path = path.as_ref().to_path_buf();
        let cx = Cx(&path);
        let mut args = match env_args {
            serde_json::Value::Object(m) => m.clone(),
            other => {
                return Err(DataError::Invalid {
                    what: format!("env_args for dataset `{}`", path.display()),
                    value: other.to_string(),
                    accepted: "a JSON object such as {\"env_name\": ..., \"type\": ..., \"env_kwargs\": {...}}"
                        .into(),
                })
            }
        };
        args.entry("env_kwargs")
            .or_insert_with(|| serde_json::Value::Object(Default::default()));
        if path.file_name().is_none() {
            return Err(cx.err("path has no file name"));
        }
        // Unique to this process and host: two sweep shards may collect the same dataset at
        // once, and each must write its own file (the renames then publish identical content).
        let tmp_path = segbench_core::temp_names::private_temp(&path, "tmp");
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(DataError::io(parent))?;
        }
        // Checked before the first demo is written: the finished file is renamed over it.
        segbench_core::files::check_replaceable(&path).map_err(|why| cx.err(why))?;
        // What writers of this path killed earlier left (they could not clean up).
        segbench_core::temp_names::remove_dead_temps(&path, "tmp");
        let tcx = Cx(&tmp_path);
        let file = tcx.h5("creating the file", crate::h5::create_unlocked(&tmp_path))?;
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
            flat_key: None,
        })
    }

    /// Fraction of demos put in `mask/valid` by [`DatasetWriter::finish`] (default 0.1).
    pub fn set_valid_fraction(&mut self, fraction: f64) -> Result<(), DataError> {
        if !(0.0..=1.0).contains(&fraction) {
            return Err(DataError::Invalid {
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

    /// Also writes the whole observation vector, in layout order, as `obs/<key>` and
    /// `next_obs/<key>` (`(T, dim)`): robomimic's Gym environments hand a policy `{"flat":
    /// obs}`, so a robomimic policy rolled out there must have been trained on that key. The
    /// reader ignores it (it reads the layout's fields). `key` must not be a layout field.
    pub fn set_flat_obs_key(&mut self, key: &str) -> Result<(), DataError> {
        if key.is_empty() || self.layout.fields.iter().any(|f| f.name == key) {
            return Err(DataError::Invalid {
                what: "flat observation key".into(),
                value: key.to_string(),
                accepted: format!(
                    "a non-empty name other than the layout's fields ({})",
                    self.layout
                        .fields
                        .iter()
                        .map(|f| f.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            });
        }
        self.flat_key = Some(key.to_string());
        Ok(())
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
    pub fn write_demo(&mut self, demo: &Demo) -> Result<String, DataError> {
        let name = format!("demo_{}", self.next_index);
        self.write_demo_as(&name, demo)?;
        Ok(name)
    }

    /// Appends `demo` under an explicit name of the form `demo_<N>` (unique).
    pub fn write_demo_as(&mut self, name: &str, demo: &Demo) -> Result<(), DataError> {
        let tcx = Cx(&self.tmp_path);
        let index = demo_index(name)
            .filter(|_| name.len() <= MAX_NAME_LEN)
            .ok_or_else(|| DataError::Invalid {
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
            if let Some(key) = &self.flat_key {
                let dim = self.layout.dim();
                let flat: Vec<f32> = rows.iter().flat_map(|o| o.state.iter().copied()).collect();
                let what = format!("{group}/{key}");
                tcx.h5(&at(&what), write_2d(&og, key, &flat, t, dim))?;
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
    pub fn finish(mut self) -> Result<PathBuf, DataError> {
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
        // The checksum goes into the user block once the file is closed (crate::seal); seal
        // syncs the file before the rename publishes it.
        let published = crate::seal::seal(&self.tmp_path).map(drop).and_then(|()| {
            std::fs::rename(&self.tmp_path, &self.path).map_err(DataError::io(&self.path))
        });
        if let Err(e) = published {
            // A full disk or a failed rename must not leave the temporary file behind.
            let _ = std::fs::remove_file(&self.tmp_path);
            return Err(e);
        }
        Ok(self.path.clone())
    }

    fn finish_file(&mut self, file: &hdf5::File) -> Result<(), DataError> {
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
) -> Result<PathBuf, DataError> {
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

/// Error context of the writer: the file concerned.
struct Cx<'a>(&'a Path);

impl Cx<'_> {
    fn err(&self, message: impl Into<String>) -> DataError {
        DataError::dataset(self.0, message)
    }

    fn h5<T>(&self, what: &str, r: hdf5::Result<T>) -> Result<T, DataError> {
        r.map_err(|e| self.err(format!("{what}: {e}")))
    }
}
