//! Import of real robomimic low-dim datasets (7-d OSC_POSE actions) into segbench's format.
//!
//! robomimic's Lift / PickPlaceCan / NutAssemblySquare datasets share our HDF5 layout but not
//! our action: they store the 7-d input of robosuite's OSC_POSE controller, usually *deltas*
//! (`[dpos, drot, gripper]`, each in `[-1, 1]`), where ours is an absolute 8-d hand pose
//! `[x, y, z, qx, qy, qz, qw, gripper 0..1]`. What the controller does with a delta (robosuite
//! 1.2 to 1.5.2, `controllers/parts/arm/osc.py`, goal update mode "achieved"): clip each input
//! to `[input_min, input_max]` and map it linearly onto `[output_min, output_max]` (0.05 m and
//! 0.5 rad in every published dataset); the goal position is the grip site's current position
//! plus the position delta; the goal orientation is `R(drot) @ R_site`, the axis-angle delta
//! applied on the left, i.e. in the world frame (robosuite 1.5's `input_ref_frame = "base"` is
//! the same here: the Panda's base frame has identity rotation in all three tasks, measured).
//! The controller moves the grip site, whose rotation differs from the hand body that
//! `robot0_eef_quat` reports by a constant -90 degrees about z ([`PANDA_HAND_TO_SITE`]); a
//! left-multiplied delta is the same rotation in either frame, so the target hand orientation
//! is `R(drot) @ R_hand`, with no offset. Absolute-input files (`control_delta: false`, as in
//! Diffusion Policy's `*_abs` datasets) hold the site's goal rotation vector, which the offset
//! turns into the hand's. The gripper maps from robosuite's -1 open .. +1 closed to 0 .. 1.
//! So each converted action is the goal the controller set at that step, computed from the
//! step's observed pose (robomimic regenerates observations from the recorded states, so they
//! are the state the controller saw; the conversion is [`ControllerSpec::to_absolute`]).
//! Observations keep robomimic's keys in the order our robosuite tasks emit them
//! (`robot0_eef_pos`, `robot0_eef_quat`, `robot0_gripper_qpos`, `object`); the other low-dim
//! keys (joint positions, velocities) are dropped, images are ignored. `env_args.env_name`
//! maps to our task id, recorded as `env_args.segbench_id` with the conversion's settings under
//! `env_args.segbench_import`.

use std::path::Path;

use segbench_core::ObsLayout;
use serde::{Deserialize, Serialize};

use crate::contain::parse_contained;
use crate::dataset::read::{demo_dataset, to_observations, DemoSteps};
use crate::dataset::{Dataset, Demo};
use crate::error::DataError;
use crate::h5::{
    demo_index, demo_names, h5, open_data, read_json_attr, read_masks, read_obs_rows, rows_width,
    Msg,
};

mod controller;
#[cfg(test)]
mod tests;

pub use controller::{ControllerSpec, PANDA_HAND_TO_SITE};

/// One robomimic task we can evaluate on: its `env_name`, our task id and the width of its
/// `object` observation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RobomimicTask {
    /// robomimic's / robosuite's environment name.
    pub env_name: &'static str,
    /// segbench task id.
    pub task_id: &'static str,
    /// Width of the `object` observation (robosuite's object-state).
    pub object_dim: usize,
}

/// The robomimic tasks with a segbench counterpart.
pub const ROBOMIMIC_TASKS: &[RobomimicTask] = &[
    RobomimicTask {
        env_name: "Lift",
        task_id: "robosuite_lift-v0",
        object_dim: 10,
    },
    RobomimicTask {
        env_name: "PickPlaceCan",
        task_id: "robosuite_can-v0",
        object_dim: 14,
    },
    RobomimicTask {
        env_name: "NutAssemblySquare",
        task_id: "robosuite_square-v0",
        object_dim: 14,
    },
];

/// Observation keys taken from the file, in our layout's order (the robosuite adapter's).
pub const OBS_KEYS: [&str; 4] = [
    "robot0_eef_pos",
    "robot0_eef_quat",
    "robot0_gripper_qpos",
    "object",
];

/// Width of robomimic's OSC_POSE actions.
pub const ROBOMIMIC_ACTION_DIM: usize = 7;

/// What kind of demo file a path holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DatasetFormat {
    /// segbench's own: 8-d absolute actions.
    Segbench,
    /// robomimic's: 7-d OSC_POSE actions, converted on load.
    Robomimic,
}

/// What an import did (stored in `train_info.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImportReport {
    /// The robomimic file.
    pub source: String,
    /// Its `env_args.env_name`.
    pub env_name: String,
    /// The segbench task id it maps to.
    pub task: String,
    /// The controller settings the actions were read with.
    pub controller: ControllerSpec,
    /// Demos converted.
    pub demos: usize,
    /// Steps converted.
    pub steps: usize,
    /// Delta commands at the edge of the input range (the clip limited the motion there).
    pub saturated_commands: usize,
}

/// The robomimic task named `env_name`.
pub fn task_for_env_name(env_name: &str) -> Result<&'static RobomimicTask, DataError> {
    ROBOMIMIC_TASKS
        .iter()
        .find(|t| t.env_name == env_name)
        .ok_or_else(|| DataError::UnknownEnvName {
            env_name: env_name.to_string(),
            accepted: ROBOMIMIC_TASKS
                .iter()
                .map(|t| format!("{} ({})", t.env_name, t.task_id))
                .collect::<Vec<_>>()
                .join(", "),
        })
}

/// Tells a segbench dataset from a robomimic one by the width of the first demo's actions
/// (8: ours, 7: robomimic's). Anything else counts as segbench's, whose reader then reports
/// what is wrong with the file.
pub fn detect_format(path: &Path) -> Result<DatasetFormat, DataError> {
    parse_contained(path, || detect_format_unchecked(path))
}

fn detect_format_unchecked(path: &Path) -> Result<DatasetFormat, DataError> {
    let Ok((_file, data)) = open_data(path) else {
        return Ok(DatasetFormat::Segbench);
    };
    let first = data
        .member_names()
        .unwrap_or_default()
        .into_iter()
        .filter_map(|n| demo_index(&n).map(|i| (i, n)))
        .min();
    let width = first
        .and_then(|(_, n)| data.dataset(&format!("{n}/actions")).ok())
        .map(|d| d.shape());
    Ok(match width.as_deref() {
        Some([_, w]) if *w == ROBOMIMIC_ACTION_DIM => DatasetFormat::Robomimic,
        _ => DatasetFormat::Segbench,
    })
}

/// Opens a demo file of either format: segbench's as it is, robomimic's converted by
/// [`import`] (its report returned alongside).
pub fn open_any(path: &Path) -> Result<(Dataset, Option<ImportReport>), DataError> {
    // The whole read, format detection included, runs in a checking child (crate::contain).
    parse_contained(path, || open_any_unchecked(path))
}

fn open_any_unchecked(path: &Path) -> Result<(Dataset, Option<ImportReport>), DataError> {
    match detect_format_unchecked(path)? {
        DatasetFormat::Segbench => Ok((Dataset::open_unchecked(path)?, None)),
        DatasetFormat::Robomimic => {
            let (ds, report) = import_unchecked(path)?;
            Ok((ds, Some(report)))
        }
    }
}

/// Reads a robomimic low-dim file and converts it (see the module docs).
///
/// Errors name the file and the problem: no `data` group, an `env_args` that is missing,
/// not JSON, not robosuite's (type 1) or names an unknown task, an unsupported controller,
/// a missing observation key or one of the wrong width, arrays whose lengths disagree.
pub fn import(path: &Path) -> Result<(Dataset, ImportReport), DataError> {
    parse_contained(path, || import_unchecked(path))
}

fn import_unchecked(path: &Path) -> Result<(Dataset, ImportReport), DataError> {
    let fail = |message: String| DataError::Import {
        path: path.display().to_string(),
        message,
    };
    let (file, data) = open_data(path).map_err(fail)?;
    let env_args: serde_json::Value = read_json_attr(&data, "env_args", "valid JSON")
        .map_err(fail)?
        .ok_or_else(|| {
            fail("no `data` attribute `env_args`, so the task and controller are unknown".into())
        })?;
    if let Some(t) = env_args.get("type").and_then(|t| t.as_i64()) {
        if t != 1 {
            return Err(fail(format!(
                "env_args.type = {t}; only robosuite datasets (type 1) are supported"
            )));
        }
    }
    let env_name = env_args
        .get("env_name")
        .and_then(|n| n.as_str())
        .ok_or_else(|| fail("env_args has no `env_name`".into()))?
        .to_string();
    let task = task_for_env_name(&env_name)?;
    let controller = ControllerSpec::from_env_args(&env_args)
        .map_err(|e| fail(format!("env_args.env_kwargs.controller_configs: {e}")))?;

    let demo_names = demo_names(&data).map_err(fail)?;
    if demo_names.is_empty() {
        return Err(fail("`data` holds no demos".into()));
    }
    let widths = [3, 4, 2, task.object_dim];
    let sizes: Vec<(&str, usize)> = OBS_KEYS.iter().copied().zip(widths).collect();
    let layout = ObsLayout::from_sizes(&sizes);
    let mut demos = Vec::with_capacity(demo_names.len());
    let mut steps = 0;
    let mut saturated = 0;
    for name in &demo_names {
        let g = h5(&format!("opening group `data/{name}`"), data.group(name)).map_err(fail)?;
        let (demo, sat) = read_demo(&g, name, &layout, &controller).map_err(fail)?;
        steps += demo.len();
        saturated += sat;
        demos.push(demo);
    }
    let masks = read_masks(&file).map_err(fail)?;

    let report = ImportReport {
        source: path.display().to_string(),
        env_name,
        task: task.task_id.to_string(),
        controller,
        demos: demos.len(),
        steps,
        saturated_commands: saturated,
    };
    let mut env_args = env_args;
    if let Some(obj) = env_args.as_object_mut() {
        obj.insert("segbench_id".into(), serde_json::json!(task.task_id));
        obj.insert(
            "segbench_import".into(),
            serde_json::to_value(&report).unwrap_or_default(),
        );
    }
    let ds = Dataset {
        path: path.to_path_buf(),
        env_args,
        layout,
        layout_inferred: false,
        demo_names,
        demos,
        masks,
        skipped_obs_keys: Vec::new(),
    };
    Ok((ds, report))
}

/// Converts robomimic file `src` and writes the result, in segbench's format, to `dst`.
pub fn convert_file(src: &Path, dst: &Path) -> Result<ImportReport, DataError> {
    let (ds, report) = import(src)?;
    ds.write(dst)?;
    Ok(report)
}

/// One demo, converted: its 7-d commands become the controller's goals, computed from each
/// step's observed pose (read in f64, as stored); the rest is read like a segbench demo.
/// Also returns its number of saturated commands.
fn read_demo(
    g: &hdf5::Group,
    name: &str,
    layout: &ObsLayout,
    controller: &ControllerSpec,
) -> Msg<(Demo, usize)> {
    let at = format!("data/{name}");
    let ds = demo_dataset(g, name, "actions")?;
    let shape = ds.shape();
    let (t, w) = rows_width(&shape)
        .ok_or_else(|| format!("`{at}/actions` has shape {shape:?}, expected (T,) or (T, n)"))?;
    if w != ROBOMIMIC_ACTION_DIM {
        return Err(format!(
            "`{at}/actions` is {w} wide; robomimic's OSC_POSE actions are {ROBOMIMIC_ACTION_DIM} \
             (a demo of another format in the same file?)"
        ));
    }
    if t == 0 {
        return Err(format!("`{at}/actions` has no rows"));
    }
    let flat = h5(&format!("reading `{at}/actions`"), ds.read_raw::<f64>())?;
    let steps = DemoSteps::read(g, name, t)?;
    let raw = read_obs_rows::<f64>(&steps.obs_group, &format!("{at}/obs"), layout, t)?;
    let obs = to_observations(
        raw.iter()
            .map(|r| r.iter().map(|&v| v as f32).collect())
            .collect(),
    );
    let pos_at = layout
        .field("robot0_eef_pos")
        .map_err(|e| e.to_string())?
        .start;
    let quat_at = layout
        .field("robot0_eef_quat")
        .map_err(|e| e.to_string())?
        .start;
    let mut actions = Vec::with_capacity(t);
    let mut saturated = 0;
    for (i, (a, row)) in flat.chunks_exact(w).zip(&raw).enumerate() {
        if let Some(j) = a.iter().position(|v| !v.is_finite()) {
            return Err(format!("`{at}/actions` row {i} has a non-finite entry {j}"));
        }
        let p = [row[pos_at], row[pos_at + 1], row[pos_at + 2]];
        let q = [
            row[quat_at],
            row[quat_at + 1],
            row[quat_at + 2],
            row[quat_at + 3],
        ];
        let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        if !(0.5..1.5).contains(&n) {
            return Err(format!(
                "`{at}/obs/robot0_eef_quat` row {i} = {q:?} is not a unit quaternion"
            ));
        }
        let q = [q[0] / n, q[1] / n, q[2] / n, q[3] / n];
        saturated += usize::from(controller.saturated(a));
        actions.push(controller.to_absolute(a, p, q));
    }
    let demo = steps.into_demo(g, name, layout, obs, actions)?;
    Ok((demo, saturated))
}
