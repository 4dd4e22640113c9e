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
//! are the state the controller saw).
//!
//! Observations keep robomimic's keys in the order our robosuite tasks emit them
//! (`robot0_eef_pos`, `robot0_eef_quat`, `robot0_gripper_qpos`, `object`); the other low-dim
//! keys (joint positions, velocities) are dropped, images are ignored. `env_args.env_name`
//! maps to our task id, recorded as `env_args.segbench_id` with the conversion's settings under
//! `env_args.segbench_import`.

use std::collections::BTreeMap;
use std::path::Path;

use segbench_core::dataset::{read_string_attr, read_strings, Dataset, Demo};
use segbench_core::rotation::{quat_align, quat_conjugate, quat_from_rotvec, quat_mul};
use segbench_core::{Action, ObsLayout, Observation};
use serde::Serialize;

use crate::error::HarnessError;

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

/// Rotation (xyzw) from the Panda's hand body frame (`robot0_eef_quat`) to its grip site frame
/// (the one OSC_POSE moves): -90 degrees about z. Measured in robosuite 1.5.2 (`hand.T @ site`
/// at reset is `[[0, 1, 0], [-1, 0, 0], [0, 0, 1]]` in all three tasks); the robosuite tests
/// check it against the live simulator.
pub const PANDA_HAND_TO_SITE: [f64; 4] = [
    0.0,
    0.0,
    -std::f64::consts::FRAC_1_SQRT_2,
    std::f64::consts::FRAC_1_SQRT_2,
];

/// Width of robomimic's OSC_POSE actions.
pub const ROBOMIMIC_ACTION_DIM: usize = 7;

/// What kind of demo file a path holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DatasetFormat {
    /// segbench's own: 8-d absolute actions.
    Segbench,
    /// robomimic's: 7-d OSC_POSE actions, converted on load.
    Robomimic,
}

/// The OSC_POSE settings that give a 7-d action its meaning.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ControllerSpec {
    /// Delta inputs (`control_delta` / `input_type = "delta"`); false for absolute ones.
    pub delta: bool,
    /// `input_min` per axis (pos xyz, rot xyz).
    pub input_min: [f64; 6],
    /// `input_max` per axis.
    pub input_max: [f64; 6],
    /// `output_min` per axis (m, rad).
    pub output_min: [f64; 6],
    /// `output_max` per axis (m, rad).
    pub output_max: [f64; 6],
    /// False when `env_args` had no controller config and robomimic's defaults were assumed.
    pub from_env_args: bool,
}

impl ControllerSpec {
    /// robosuite's OSC_POSE defaults, which every published robomimic dataset uses: delta
    /// inputs in `[-1, 1]` mapped onto 0.05 m and 0.5 rad.
    pub fn robomimic_default() -> Self {
        ControllerSpec {
            delta: true,
            input_min: [-1.0; 6],
            input_max: [1.0; 6],
            output_min: [-0.05, -0.05, -0.05, -0.5, -0.5, -0.5],
            output_max: [0.05, 0.05, 0.05, 0.5, 0.5, 0.5],
            from_env_args: false,
        }
    }

    /// Reads `env_args.env_kwargs.controller_configs`, in robosuite <= 1.4's form
    /// (`{"type": "OSC_POSE", "control_delta": ..}`) or 1.5's composite form
    /// (`{"body_parts": {"right": {"type": "OSC_POSE", "input_type": .., "input_ref_frame": ..}}}`).
    /// Without one, robomimic's defaults. Errors name the unsupported setting.
    pub fn from_env_args(env_args: &serde_json::Value) -> Result<Self, String> {
        let Some(cfg) = env_args
            .get("env_kwargs")
            .and_then(|k| k.get("controller_configs"))
            .filter(|c| !c.is_null())
        else {
            return Ok(Self::robomimic_default());
        };
        let arm = match cfg.get("body_parts").and_then(|b| b.as_object()) {
            Some(parts) => parts
                .get("right")
                .or_else(|| {
                    parts
                        .values()
                        .find(|p| p.get("type").and_then(|t| t.as_str()) == Some("OSC_POSE"))
                })
                .ok_or_else(|| {
                    format!(
                        "controller_configs.body_parts has no `right` arm or OSC_POSE part \
                         (parts: {})",
                        parts.keys().cloned().collect::<Vec<_>>().join(", ")
                    )
                })?,
            None => cfg,
        };
        let kind = arm.get("type").and_then(|t| t.as_str()).unwrap_or("?");
        if kind != "OSC_POSE" {
            return Err(format!(
                "controller type `{kind}` (accepted: OSC_POSE, the controller of robomimic's \
                 low-dim datasets)"
            ));
        }
        if let Some(m) = arm.get("impedance_mode").and_then(|m| m.as_str()) {
            if m != "fixed" {
                return Err(format!(
                    "impedance_mode `{m}` (accepted: fixed; variable impedance adds gains to \
                     the action)"
                ));
            }
        }
        if arm.get("control_ori").and_then(|v| v.as_bool()) == Some(false) {
            return Err("control_ori = false (accepted: true, 6-DoF pose control)".into());
        }
        if let Some(f) = arm.get("input_ref_frame").and_then(|f| f.as_str()) {
            // "base": the Panda's base is unrotated in Lift, Can and Square, so base-frame
            // deltas are world-frame deltas.
            if f != "world" && f != "base" {
                return Err(format!("input_ref_frame `{f}` (accepted: world, base)"));
            }
        }
        let delta = match (
            arm.get("control_delta").and_then(|v| v.as_bool()),
            arm.get("input_type").and_then(|v| v.as_str()),
        ) {
            (Some(d), _) => d,
            (None, Some("delta")) | (None, None) => true,
            (None, Some("absolute")) => false,
            (None, Some(other)) => {
                return Err(format!("input_type `{other}` (accepted: delta, absolute)"))
            }
        };
        let d = Self::robomimic_default();
        let axes = |key: &str, default: [f64; 6]| -> Result<[f64; 6], String> {
            match arm.get(key) {
                None | Some(serde_json::Value::Null) => Ok(default),
                Some(serde_json::Value::Number(n)) => n
                    .as_f64()
                    .map(|v| [v; 6])
                    .ok_or_else(|| format!("`{key}` = {n} is not a number")),
                Some(serde_json::Value::Array(a)) if a.len() == 6 => {
                    let mut out = [0.0; 6];
                    for (o, v) in out.iter_mut().zip(a) {
                        *o = v
                            .as_f64()
                            .ok_or_else(|| format!("`{key}` has a non-number entry {v}"))?;
                    }
                    Ok(out)
                }
                Some(other) => Err(format!(
                    "`{key}` = {other} (accepted: a number or 6 numbers)"
                )),
            }
        };
        let spec = ControllerSpec {
            delta,
            input_min: axes("input_min", d.input_min)?,
            input_max: axes("input_max", d.input_max)?,
            output_min: axes("output_min", d.output_min)?,
            output_max: axes("output_max", d.output_max)?,
            from_env_args: true,
        };
        for i in 0..6 {
            let nonempty = spec.input_max[i] > spec.input_min[i];
            if !nonempty {
                return Err(format!(
                    "input range [{}, {}] of axis {i} is empty",
                    spec.input_min[i], spec.input_max[i]
                ));
            }
        }
        Ok(spec)
    }

    /// robosuite's `scale_action`: clip to the input range, map linearly onto the output range.
    fn scale(&self, a: &[f64]) -> [f64; 6] {
        let mut out = [0.0; 6];
        for i in 0..6 {
            let (lo, hi) = (self.input_min[i], self.input_max[i]);
            let (olo, ohi) = (self.output_min[i], self.output_max[i]);
            let scale = (ohi - olo).abs() / (hi - lo).abs();
            out[i] = (a[i].clamp(lo, hi) - (hi + lo) / 2.0) * scale + (ohi + olo) / 2.0;
        }
        out
    }

    /// Whether command `a` reaches the input range's edge on some axis (the clip limits it).
    pub fn saturated(&self, a: &[f64]) -> bool {
        self.delta && (0..6).any(|i| a[i] >= self.input_max[i] || a[i] <= self.input_min[i])
    }

    /// The absolute action the controller's goal for 7-d command `a` amounts to, given the
    /// observed grip-site position and hand quaternion (xyzw) at that step.
    pub fn to_absolute(&self, a: &[f64], eef_pos: [f64; 3], eef_quat: [f64; 4]) -> Action {
        let (pos, quat) = if self.delta {
            let s = self.scale(a);
            let rot = quat_from_rotvec([s[3], s[4], s[5]]);
            (
                [eef_pos[0] + s[0], eef_pos[1] + s[1], eef_pos[2] + s[2]],
                quat_mul(rot, eef_quat),
            )
        } else {
            let site = quat_from_rotvec([a[3], a[4], a[5]]);
            (
                [a[0], a[1], a[2]],
                quat_mul(site, quat_conjugate(PANDA_HAND_TO_SITE)),
            )
        };
        // Same hemisphere as the observed orientation: no sign flips along a demo.
        let q = quat_align(quat, eef_quat);
        let grip = ((a[6] + 1.0) / 2.0).clamp(0.0, 1.0);
        Action::new(
            [pos[0] as f32, pos[1] as f32, pos[2] as f32],
            [q[0] as f32, q[1] as f32, q[2] as f32, q[3] as f32],
            grip as f32,
        )
    }
}

/// What an import did (stored in `train_info.json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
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
pub fn task_for_env_name(env_name: &str) -> Result<&'static RobomimicTask, HarnessError> {
    ROBOMIMIC_TASKS
        .iter()
        .find(|t| t.env_name == env_name)
        .ok_or_else(|| HarnessError::Invalid {
            what: "robomimic env_name".into(),
            value: env_name.to_string(),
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
pub fn detect_format(path: &Path) -> Result<DatasetFormat, HarnessError> {
    let Ok(file) = hdf5::File::open(path) else {
        return Ok(DatasetFormat::Segbench);
    };
    let Ok(data) = file.group("data") else {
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
pub fn open_any(path: &Path) -> Result<(Dataset, Option<ImportReport>), HarnessError> {
    match detect_format(path)? {
        DatasetFormat::Segbench => Ok((Dataset::open(path)?, None)),
        DatasetFormat::Robomimic => {
            let (ds, report) = import(path)?;
            Ok((ds, Some(report)))
        }
    }
}

/// Reads a robomimic low-dim file and converts it (see the module docs).
///
/// Errors name the file and the problem: no `data` group, an `env_args` that is missing,
/// not JSON, not robosuite's (type 1) or names an unknown task, an unsupported controller,
/// a missing observation key or one of the wrong width, arrays whose lengths disagree.
pub fn import(path: &Path) -> Result<(Dataset, ImportReport), HarnessError> {
    let fail = |message: String| HarnessError::Format {
        path: path.display().to_string(),
        message,
    };
    let file =
        hdf5::File::open(path).map_err(|e| fail(format!("not a readable HDF5 file ({e})")))?;
    let data = file
        .group("data")
        .map_err(|_| fail("no `data` group, so not a robomimic dataset".into()))?;
    let env_args: serde_json::Value = match read_string_attr(&data, "env_args")
        .map_err(|e| fail(format!("`data` attribute `env_args`: {e}")))?
    {
        Some(s) => serde_json::from_str(&s)
            .map_err(|e| fail(format!("`data` attribute `env_args` is not JSON: {e}")))?,
        None => {
            return Err(fail(
                "no `data` attribute `env_args`, so the task and controller are unknown".into(),
            ))
        }
    };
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

    let mut names: Vec<(u64, String)> = Vec::new();
    for n in data
        .member_names()
        .map_err(|e| fail(format!("listing `data`: {e}")))?
    {
        match demo_index(&n) {
            Some(i) => names.push((i, n)),
            None => {
                return Err(fail(format!(
                    "unexpected member `data/{n}` (expected demo_<N>)"
                )))
            }
        }
    }
    names.sort();
    let demo_names: Vec<String> = names.into_iter().map(|(_, n)| n).collect();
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
        let g = data
            .group(name)
            .map_err(|e| fail(format!("opening `data/{name}`: {e}")))?;
        let (demo, sat) = read_demo(&g, name, &layout, &controller).map_err(fail)?;
        steps += demo.len();
        saturated += sat;
        demos.push(demo);
    }

    let mut masks = BTreeMap::new();
    if let Ok(mg) = file.group("mask") {
        for key in mg.member_names().unwrap_or_default() {
            let ds = mg
                .dataset(&key)
                .map_err(|e| fail(format!("opening `mask/{key}`: {e}")))?;
            let v = read_strings(&ds).map_err(|e| fail(format!("`mask/{key}`: {e}")))?;
            masks.insert(key, v);
        }
    }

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
pub fn convert_file(src: &Path, dst: &Path) -> Result<ImportReport, HarnessError> {
    let (ds, report) = import(src)?;
    ds.write(dst)?;
    Ok(report)
}

/// `N` of a `demo_<N>` name.
fn demo_index(name: &str) -> Option<u64> {
    let digits = name.strip_prefix("demo_")?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// A `(rows, width)` float dataset `at` of group `g`, as f64; `(T,)` counts as width 1.
fn read_matrix(g: &hdf5::Group, key: &str, at: &str) -> Result<(usize, usize, Vec<f64>), String> {
    if !g.link_exists(key) {
        return Err(format!("`{at}/{key}` is missing"));
    }
    let ds = g
        .dataset(key)
        .map_err(|e| format!("opening `{at}/{key}`: {e}"))?;
    let (rows, width) = match ds.shape().as_slice() {
        [t] => (*t, 1),
        [t, w] => (*t, *w),
        other => {
            return Err(format!(
                "`{at}/{key}` has shape {other:?}, expected (T,) or (T, n)"
            ))
        }
    };
    let flat = ds
        .read_raw::<f64>()
        .map_err(|e| format!("reading `{at}/{key}`: {e}"))?;
    Ok((rows, width, flat))
}

/// The layout's fields from obs group `og`, as rows of f32.
fn read_obs(
    og: &hdf5::Group,
    at: &str,
    layout: &ObsLayout,
    t: usize,
) -> Result<(Vec<Observation>, Vec<Vec<f64>>), String> {
    let mut rows = vec![vec![0.0f64; layout.dim()]; t];
    for f in &layout.fields {
        let (n, w, flat) = read_matrix(og, &f.name, at)?;
        if n != t || w != f.len {
            return Err(format!(
                "`{at}/{}` has shape [{n}, {w}], expected [{t}, {}] ({t} steps; `{}` is {} wide \
                 in this task)",
                f.name, f.len, f.name, f.len
            ));
        }
        for (row, chunk) in rows.iter_mut().zip(flat.chunks_exact(w)) {
            row[f.start..f.start + f.len].copy_from_slice(chunk);
        }
    }
    let obs = rows
        .iter()
        .map(|r| Observation::new(r.iter().map(|&v| v as f32).collect()))
        .collect();
    Ok((obs, rows))
}

/// One demo, converted; also returns its number of saturated commands.
fn read_demo(
    g: &hdf5::Group,
    name: &str,
    layout: &ObsLayout,
    controller: &ControllerSpec,
) -> Result<(Demo, usize), String> {
    let at = format!("data/{name}");
    let (t, w, flat) = read_matrix(g, "actions", &at)?;
    if w != ROBOMIMIC_ACTION_DIM {
        return Err(format!(
            "`{at}/actions` is {w} wide; robomimic's OSC_POSE actions are {ROBOMIMIC_ACTION_DIM} \
             (a demo of another format in the same file?)"
        ));
    }
    if t == 0 {
        return Err(format!("`{at}/actions` has no rows"));
    }
    if !g.link_exists("obs") {
        return Err(format!(
            "`{at}` has no `obs` group (raw robosuite demos need robomimic's \
             dataset_states_to_obs first)"
        ));
    }
    let og = g
        .group("obs")
        .map_err(|e| format!("opening `{at}/obs`: {e}"))?;
    let (obs, raw) = read_obs(&og, &format!("{at}/obs"), layout, t)?;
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
    let next_obs = if g.link_exists("next_obs") {
        let ng = g
            .group("next_obs")
            .map_err(|e| format!("opening `{at}/next_obs`: {e}"))?;
        read_obs(&ng, &format!("{at}/next_obs"), layout, t)?.0
    } else {
        let mut n = obs[1..].to_vec();
        n.push(obs[t - 1].clone());
        n
    };
    let (rt, _, rewards) = read_matrix(g, "rewards", &at)?;
    let (dt, _, dones) = read_matrix(g, "dones", &at)?;
    if rt != t || dt != t {
        return Err(format!(
            "`{at}` has {t} actions but {rt} rewards and {dt} dones"
        ));
    }
    let states = if g.link_exists("states") {
        let (st, sw, flat) = read_matrix(g, "states", &at)?;
        if st != t {
            return Err(format!("`{at}/states` has {st} rows but `actions` has {t}"));
        }
        flat.chunks_exact(sw).map(<[f64]>::to_vec).collect()
    } else {
        vec![Vec::new(); t]
    };
    let model_file = read_string_attr(g, "model_file").unwrap_or(None);
    Ok((
        Demo {
            obs,
            next_obs,
            actions,
            rewards: rewards.iter().map(|&r| r as f32).collect(),
            dones: dones.iter().map(|&d| d != 0.0).collect(),
            states,
            model_file,
        },
        saturated,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use hdf5::types::VarLenUnicode;
    use segbench_core::rotation::quat_geodesic_distance;

    fn close(a: &[f32], b: &[f64], tol: f64) -> bool {
        a.iter()
            .zip(b)
            .all(|(x, y)| (f64::from(*x) - y).abs() <= tol)
    }

    #[test]
    fn delta_commands_become_the_controller_goal() {
        let c = ControllerSpec::robomimic_default();
        // Hand pointing down (half turn about x), rotated 1.2 rad about z.
        let down = quat_mul(quat_from_rotvec([0.0, 0.0, 1.2]), [1.0, 0.0, 0.0, 0.0]);
        let p = [0.1, -0.2, 0.9];
        // Position: 0.05 m per unit, clipped at 1 (the 2.0 counts as 1).
        let a = c.to_absolute(&[0.5, -1.0, 2.0, 0.0, 0.0, 0.0, -1.0], p, down);
        assert!(close(&a.0[..3], &[0.125, -0.25, 0.95], 1e-6), "{a:?}");
        assert!(close(&a.0[3..7], &down, 1e-6));
        assert_eq!(a.gripper(), 0.0);
        // Rotation: 1.0 about world z is 0.5 rad, applied on the left (world frame).
        let a = c.to_absolute(&[0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0], p, down);
        let want = quat_from_rotvec([0.0, 0.0, 1.7]);
        let want = quat_mul(want, [1.0, 0.0, 0.0, 0.0]);
        let got = [a.0[3], a.0[4], a.0[5], a.0[6]].map(f64::from);
        assert!(
            quat_geodesic_distance(got, want) < 1e-6,
            "{got:?} vs {want:?}"
        );
        assert_eq!(a.gripper(), 1.0);
        // A world-x delta on a downward hand is not the hand-frame x rotation.
        let a = c.to_absolute(&[0.0, 0.0, 0.0, 0.4, 0.0, 0.0, 0.0], p, down);
        let world = quat_mul(quat_from_rotvec([0.2, 0.0, 0.0]), down);
        let local = quat_mul(down, quat_from_rotvec([0.2, 0.0, 0.0]));
        let got = [a.0[3], a.0[4], a.0[5], a.0[6]].map(f64::from);
        assert!(quat_geodesic_distance(got, world) < 1e-6);
        assert!(quat_geodesic_distance(got, local) > 0.1);
        assert!((a.gripper() - 0.5).abs() < 1e-6);
        assert!(c.saturated(&[1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]));
        assert!(!c.saturated(&[0.99, 0.0, 0.0, 0.0, 0.0, -0.99, 1.0]));
    }

    #[test]
    fn absolute_commands_move_the_site_not_the_hand() {
        let c = ControllerSpec {
            delta: false,
            ..ControllerSpec::robomimic_default()
        };
        // Site at identity rotation: the hand is the site turned back by +90 degrees about z.
        let a = c.to_absolute(
            &[0.3, 0.1, 1.0, 0.0, 0.0, 0.0, 1.0],
            [0.0; 3],
            [0.0, 0.0, 0.0, 1.0],
        );
        assert!(close(&a.0[..3], &[0.3, 0.1, 1.0], 1e-7));
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!(close(&a.0[3..7], &[0.0, 0.0, h, h], 1e-6), "{a:?}");
        assert!(!c.saturated(&[5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 1.0]));
    }

    #[test]
    fn controller_configs_of_each_robosuite_generation_parse() {
        let old = serde_json::json!({"env_kwargs": {"controller_configs": {
            "type": "OSC_POSE", "input_max": 1, "input_min": -1,
            "output_max": [0.05, 0.05, 0.05, 0.5, 0.5, 0.5],
            "output_min": [-0.05, -0.05, -0.05, -0.5, -0.5, -0.5],
            "impedance_mode": "fixed", "control_delta": true}}});
        let spec = ControllerSpec::from_env_args(&old).unwrap();
        assert!(spec.delta && spec.from_env_args);
        assert_eq!(
            spec.output_max,
            ControllerSpec::robomimic_default().output_max
        );
        let new = serde_json::json!({"env_kwargs": {"controller_configs": {
            "type": "BASIC", "body_parts": {"right": {"type": "OSC_POSE",
            "input_type": "absolute", "input_ref_frame": "base", "output_max": 0.1}}}}});
        let spec = ControllerSpec::from_env_args(&new).unwrap();
        assert!(!spec.delta);
        assert_eq!(spec.output_max, [0.1; 6]);
        assert!(
            !ControllerSpec::from_env_args(&serde_json::json!({}))
                .unwrap()
                .from_env_args
        );
        for (bad, word) in [
            (r#"{"type": "JOINT_VELOCITY"}"#, "JOINT_VELOCITY"),
            (
                r#"{"type": "OSC_POSE", "impedance_mode": "variable"}"#,
                "variable",
            ),
            (r#"{"type": "OSC_POSE", "input_ref_frame": "eef"}"#, "eef"),
            (
                r#"{"type": "OSC_POSE", "output_max": [1, 2]}"#,
                "output_max",
            ),
        ] {
            let cfg: serde_json::Value = serde_json::from_str(bad).unwrap();
            let args = serde_json::json!({"env_kwargs": {"controller_configs": cfg}});
            let e = ControllerSpec::from_env_args(&args).unwrap_err();
            assert!(e.contains(word), "{bad}: {e}");
        }
    }

    /// A two-demo robomimic-style file written the way h5py writes one (float64 arrays,
    /// int64 dones, variable-length string attributes), with extra obs keys.
    fn write_robomimic(path: &Path, env_args: &str, object_dim: usize, quat_key: &str) {
        let f = hdf5::File::create(path).unwrap();
        let data = f.create_group("data").unwrap();
        let s: VarLenUnicode = env_args.parse().unwrap();
        data.new_attr::<VarLenUnicode>()
            .shape(())
            .create("env_args")
            .unwrap()
            .write_scalar(&s)
            .unwrap();
        let h = std::f64::consts::FRAC_1_SQRT_2;
        for (d, t) in [(0usize, 3usize), (1, 2)] {
            let g = data.create_group(&format!("demo_{d}")).unwrap();
            let og = g.create_group("obs").unwrap();
            let put = |g: &hdf5::Group, k: &str, w: usize, v: Vec<f64>| {
                g.new_dataset::<f64>()
                    .shape((t, w))
                    .create(k)
                    .unwrap()
                    .write_raw(&v)
                    .unwrap();
            };
            let pos: Vec<f64> = (0..t).flat_map(|i| [0.1 * i as f64, 0.0, 1.0]).collect();
            put(&og, "robot0_eef_pos", 3, pos);
            put(&og, quat_key, 4, [h, h, 0.0, 0.0].repeat(t));
            put(&og, "robot0_gripper_qpos", 2, vec![0.02; 2 * t]);
            put(&og, "object", object_dim, vec![d as f64; object_dim * t]);
            put(&og, "robot0_joint_pos", 7, vec![0.0; 7 * t]);
            let act: Vec<f64> = (0..t)
                .flat_map(|i| {
                    [
                        0.2,
                        0.0,
                        -0.2,
                        0.0,
                        0.0,
                        0.0,
                        if i == 0 { -1.0 } else { 1.0 },
                    ]
                })
                .collect();
            put(&g, "actions", 7, act);
            g.new_dataset::<f64>()
                .shape(t)
                .create("rewards")
                .unwrap()
                .write_raw(&vec![0.0; t])
                .unwrap();
            let mut dones = vec![0i64; t];
            dones[t - 1] = 1;
            g.new_dataset::<i64>()
                .shape(t)
                .create("dones")
                .unwrap()
                .write_raw(&dones)
                .unwrap();
            put(&g, "states", 5, vec![0.5; 5 * t]);
        }
        let mg = f.create_group("mask").unwrap();
        let names: Vec<VarLenUnicode> = vec!["demo_1".parse().unwrap()];
        mg.new_dataset::<VarLenUnicode>()
            .shape(1)
            .create("valid")
            .unwrap()
            .write_raw(&names)
            .unwrap();
    }

    const LIFT_ARGS: &str = r#"{"env_name": "Lift", "type": 1, "env_kwargs":
        {"controller_configs": {"type": "OSC_POSE", "control_delta": true}}}"#;

    #[test]
    fn a_robomimic_file_converts_and_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let src = dir.path().join("low_dim.hdf5");
        write_robomimic(&src, LIFT_ARGS, 10, "robot0_eef_quat");
        assert_eq!(detect_format(&src).unwrap(), DatasetFormat::Robomimic);
        let (ds, report) = open_any(&src).unwrap();
        let report = report.unwrap();
        assert_eq!(report.task, "robosuite_lift-v0");
        assert_eq!((report.demos, report.steps), (2, 5));
        assert_eq!(ds.env_args["segbench_id"], "robosuite_lift-v0");
        assert_eq!(ds.env_args["env_name"], "Lift");
        let names: Vec<&str> = ds.layout.fields.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names, OBS_KEYS);
        assert_eq!(ds.layout.dim(), 19);
        let d = &ds.demos[0];
        // obs row 1: eef at x = 0.1; the action adds 0.2 * 0.05 in x, -0.01 in z.
        assert!(close(&d.actions[1].0[..3], &[0.11, 0.0, 0.99], 1e-6));
        assert_eq!(d.actions[0].gripper(), 0.0);
        assert_eq!(d.actions[1].gripper(), 1.0);
        assert_eq!(d.obs[1].state[..3], [0.1f32, 0.0, 1.0]);
        assert_eq!(d.next_obs[0], d.obs[1]);
        assert_eq!(d.dones, vec![false, false, true]);
        assert_eq!(d.states[0], vec![0.5; 5]);
        assert_eq!(ds.demos[1].obs[0].state[9..], [1.0f32; 10]);
        assert_eq!(ds.masks["valid"], vec!["demo_1".to_string()]);

        // The converted file is a segbench dataset that reopens unchanged.
        let dst = dir.path().join("converted.hdf5");
        convert_file(&src, &dst).unwrap();
        assert_eq!(detect_format(&dst).unwrap(), DatasetFormat::Segbench);
        let (back, none) = open_any(&dst).unwrap();
        assert!(none.is_none());
        assert_eq!(back.demos, ds.demos);
        assert_eq!(back.layout, ds.layout);
        assert_eq!(back.env_args["segbench_id"], "robosuite_lift-v0");
    }

    #[test]
    fn bad_robomimic_files_name_the_problem() {
        let dir = tempfile::tempdir().unwrap();
        let case = |name: &str, args: &str, object_dim: usize, quat_key: &str| {
            let p = dir.path().join(name);
            write_robomimic(&p, args, object_dim, quat_key);
            import(&p).unwrap_err().to_string()
        };
        let e = case(
            "tool.hdf5",
            r#"{"env_name": "ToolHang", "type": 1}"#,
            10,
            "robot0_eef_quat",
        );
        assert!(e.contains("ToolHang") && e.contains("PickPlaceCan"), "{e}");
        let e = case("wide.hdf5", LIFT_ARGS, 14, "robot0_eef_quat");
        assert!(
            e.contains("data/demo_0/obs/object") && e.contains("[3, 10]"),
            "{e}"
        );
        let e = case("noquat.hdf5", LIFT_ARGS, 10, "robot0_eef_quat_site");
        assert!(
            e.contains("`data/demo_0/obs/robot0_eef_quat` is missing"),
            "{e}"
        );
        let e = case(
            "gym.hdf5",
            r#"{"env_name": "Lift", "type": 2}"#,
            10,
            "robot0_eef_quat",
        );
        assert!(e.contains("type 1"), "{e}");
    }
}
