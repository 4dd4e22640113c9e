//! Reading a robomimic-layout file into a [`Dataset`], and the per-demo reading both this
//! reader and the robomimic importer share ([`DemoSteps`]).

use std::path::Path;

use segbench_core::{Action, ObsLayout, Observation, ACTION_DIM};

use super::layout::infer_layout;
use super::{Dataset, Demo, LAYOUT_ATTR};
use crate::contain::parse_contained;
use crate::error::DataError;
use crate::h5::{
    demo_names, h5, open_data, read_json_attr, read_masks, read_obs_rows, read_string_attr,
    rows_width, Msg,
};

impl Dataset {
    /// Reads a robomimic-layout file; see the module docs for what is accepted.
    ///
    /// Errors ([`DataError::Dataset`], naming the file and the problem): missing file, not an
    /// HDF5 file, no `data` group, a member of `data` that is not `demo_<N>`, a demo missing
    /// `obs`, `actions`, `rewards` or `dones`, actions not 8 wide, arrays whose lengths
    /// disagree, obs keys that differ between demos, malformed `env_args` or layout JSON.
    ///
    /// The file is parsed in a child process (`crate::contain`) after its checksum is
    /// verified (`crate::seal`), so a file that crashes libhdf5 is an error naming it, not
    /// the end of this process.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, DataError> {
        let path = path.as_ref();
        parse_contained(path, || Self::open_unchecked(path))
    }

    /// [`Dataset::open`] without the child process: for callers that checked the file
    /// already.
    pub(crate) fn open_unchecked(path: &Path) -> Result<Self, DataError> {
        read_dataset(path).map_err(|message| DataError::dataset(path, message))
    }
}

fn read_dataset(path: &Path) -> Msg<Dataset> {
    let (file, data) = open_data(path)?;
    let env_args =
        read_json_attr(&data, "env_args", "valid JSON")?.unwrap_or(serde_json::Value::Null);
    let stored_layout: Option<ObsLayout> = read_json_attr(&data, LAYOUT_ATTR, "a layout")?;
    let demo_names = demo_names(&data)?;

    let layout_inferred = stored_layout.is_none();
    let mut skipped = Vec::new();
    let layout = match stored_layout {
        // Checked before anything is sized from it (a forged attribute must not allocate).
        Some(l) => {
            l.validate()
                .map_err(|e| format!("attribute `{LAYOUT_ATTR}`: {e}"))?;
            l
        }
        None => match demo_names.first() {
            None => ObsLayout::default(),
            Some(first) => infer_layout(&data, first, &mut skipped)?,
        },
    };

    let mut demos = Vec::with_capacity(demo_names.len());
    for name in &demo_names {
        let g = h5(&format!("opening group `data/{name}`"), data.group(name))?;
        demos.push(read_demo(&g, name, &layout, layout_inferred, &skipped)?);
    }

    Ok(Dataset {
        path: path.to_path_buf(),
        env_args,
        layout,
        layout_inferred,
        demo_names,
        demos,
        masks: read_masks(&file)?,
        skipped_obs_keys: skipped,
    })
}

/// One segbench demo: 8-d absolute actions as stored.
fn read_demo(
    g: &hdf5::Group,
    name: &str,
    layout: &ObsLayout,
    layout_inferred: bool,
    skipped: &[String],
) -> Msg<Demo> {
    let at = format!("data/{name}");
    let actions_ds = demo_dataset(g, name, "actions")?;
    let shape = actions_ds.shape();
    let t = match shape.as_slice() {
        [t, w] if *w == ACTION_DIM => *t,
        _ => {
            return Err(format!(
                "`{at}/actions` has shape {shape:?}, expected [T, {ACTION_DIM}] (absolute \
                 [x, y, z, qx, qy, qz, qw, gripper]; robomimic's 7-d delta OSC_POSE actions \
                 are converted by `segbench train --dataset`)"
            ))
        }
    };
    if t == 0 {
        return Err(format!("`{at}/actions` has no rows"));
    }
    let flat = h5(
        &format!("reading `{at}/actions`"),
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

    let steps = DemoSteps::read(g, name, t)?;
    if layout_inferred {
        // Foreign files: every demo must have exactly the keys the layout was inferred from.
        let mut keys = h5(
            &format!("listing `{at}/obs`"),
            steps.obs_group.member_names(),
        )?;
        keys.retain(|k| !skipped.contains(k));
        keys.sort();
        let expect: Vec<&str> = layout.fields.iter().map(|f| f.name.as_str()).collect();
        if keys != expect {
            return Err(format!(
                "`{at}/obs` has keys [{}] but the first demo has [{}]",
                keys.join(", "),
                expect.join(", ")
            ));
        }
    }
    let obs = to_observations(read_obs_rows::<f32>(
        &steps.obs_group,
        &format!("{at}/obs"),
        layout,
        t,
    )?);
    steps.into_demo(g, name, layout, obs, actions)
}

/// Flat f32 rows as observations.
pub(crate) fn to_observations(rows: Vec<Vec<f32>>) -> Vec<Observation> {
    rows.into_iter().map(Observation::new).collect()
}

/// Dataset `what` of demo group `g` (`data/{name}`), which must exist.
pub(crate) fn demo_dataset(g: &hdf5::Group, name: &str, what: &str) -> Msg<hdf5::Dataset> {
    if !g.link_exists(what) {
        return Err(format!("`data/{name}` is missing `{what}`"));
    }
    h5(&format!("opening `data/{name}/{what}`"), g.dataset(what))
}

/// The `obs` group of demo group `g` (`data/{name}`), which must exist.
pub(crate) fn obs_group(g: &hdf5::Group, name: &str) -> Msg<hdf5::Group> {
    if !g.link_exists("obs") {
        return Err(format!(
            "`data/{name}` has no `obs` group (raw robosuite demos need robomimic's \
             dataset_states_to_obs conversion first)"
        ));
    }
    h5(&format!("opening `data/{name}/obs`"), g.group("obs"))
}

/// What every demo group holds besides its actions and observations, read the same way for
/// segbench's files and robomimic's: `rewards` and `dones` (`(T,)`), `states` (`(T, S)`,
/// optional) and the `obs` group (whose fields each reader takes its own way).
pub(crate) struct DemoSteps {
    /// Reward after each action.
    pub(crate) rewards: Vec<f32>,
    /// Episode end flags (bool or integer 0/1 on disk).
    pub(crate) dones: Vec<bool>,
    /// Simulator states (rows of width 0 when the demo has none).
    pub(crate) states: Vec<Vec<f64>>,
    /// The demo's `obs` group.
    pub(crate) obs_group: hdf5::Group,
}

impl DemoSteps {
    /// Reads demo `data/{name}` (group `g`), which has `t` actions.
    pub(crate) fn read(g: &hdf5::Group, name: &str, t: usize) -> Msg<Self> {
        let at = |what: &str| format!("data/{name}/{what}");
        let check_rows = |what: &str, shape: &[usize], one_d: bool| -> Msg<()> {
            let ok = match shape {
                [n] => *n == t,
                [n, _] => *n == t && !one_d,
                _ => false,
            };
            if ok {
                Ok(())
            } else {
                Err(format!(
                    "`{}` has shape {shape:?} but `actions` has {t} rows",
                    at(what)
                ))
            }
        };

        let rewards_ds = demo_dataset(g, name, "rewards")?;
        check_rows("rewards", &rewards_ds.shape(), true)?;
        let rewards = h5(
            &format!("reading `{}`", at("rewards")),
            rewards_ds.read_raw::<f32>(),
        )?;

        let dones_ds = demo_dataset(g, name, "dones")?;
        check_rows("dones", &dones_ds.shape(), true)?;
        let is_bool = matches!(
            dones_ds.dtype().and_then(|d| d.to_descriptor()),
            Ok(hdf5::types::TypeDescriptor::Boolean)
        );
        let reading = format!("reading `{}`", at("dones"));
        let dones: Vec<bool> = if is_bool {
            h5(&reading, dones_ds.read_raw::<bool>())?
        } else {
            h5(&reading, dones_ds.read_raw::<i64>())?
                .into_iter()
                .map(|d| d != 0)
                .collect()
        };

        let states = if g.link_exists("states") {
            let ds = h5(&format!("opening `{}`", at("states")), g.dataset("states"))?;
            let shape = ds.shape();
            check_rows("states", &shape, false)?;
            let s = rows_width(&shape).map_or(0, |(_, w)| w);
            let flat = h5(&format!("reading `{}`", at("states")), ds.read_raw::<f64>())?;
            if s == 0 {
                vec![Vec::new(); t]
            } else {
                flat.chunks_exact(s).map(<[f64]>::to_vec).collect()
            }
        } else {
            vec![Vec::new(); t]
        };

        let obs_group = obs_group(g, name)?;
        Ok(DemoSteps {
            rewards,
            dones,
            states,
            obs_group,
        })
    }

    /// The whole demo: `next_obs` (read, or `obs` shifted one step with the last row
    /// repeated), the `num_samples` attribute checked against `T`, `model_file`.
    pub(crate) fn into_demo(
        self,
        g: &hdf5::Group,
        name: &str,
        layout: &ObsLayout,
        obs: Vec<Observation>,
        actions: Vec<Action>,
    ) -> Msg<Demo> {
        let t = actions.len();
        let at = format!("data/{name}");
        let next_obs = if g.link_exists("next_obs") {
            let ng = h5(&format!("opening `{at}/next_obs`"), g.group("next_obs"))?;
            to_observations(read_obs_rows::<f32>(
                &ng,
                &format!("{at}/next_obs"),
                layout,
                t,
            )?)
        } else {
            let mut n: Vec<Observation> = obs[1..].to_vec();
            n.push(obs[t - 1].clone());
            n
        };

        if g.attr_names()
            .map(|a| a.iter().any(|n| n == "num_samples"))
            .unwrap_or(false)
        {
            let n = h5(
                &format!("reading `{at}/` attribute `num_samples`"),
                g.attr("num_samples").and_then(|a| a.read_scalar::<i64>()),
            )?;
            if n != t as i64 {
                return Err(format!(
                    "`{at}` attribute num_samples is {n} but `actions` has {t} rows"
                ));
            }
        }
        let model_file = read_string_attr(g, "model_file")
            .map_err(|e| format!("`{at}` attribute `model_file`: {e}"))?;

        Ok(Demo {
            obs,
            next_obs,
            actions,
            rewards: self.rewards,
            dones: self.dones,
            states: self.states,
            model_file,
        })
    }
}
