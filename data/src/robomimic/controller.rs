//! robosuite's OSC_POSE controller settings and the conversion of one 7-d robomimic action
//! (delta or absolute input) into the absolute hand-pose goal the controller set from it:
//! clip and scale the input, add the position delta to the observed position, rotate the
//! observed orientation by the rotation delta on the left (world frame), and map the
//! gripper from -1 open .. +1 closed to 0 .. 1.

use segbench_core::rotation::{quat_align, quat_conjugate, quat_from_rotvec, quat_mul};
use segbench_core::Action;
use serde::{Deserialize, Serialize};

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

/// The OSC_POSE settings that give a 7-d action its meaning.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use segbench_core::rotation::quat_geodesic_distance;

    /// Whether `a` and `b` agree within `tol` element by element.
    pub(in crate::robomimic) fn close(a: &[f32], b: &[f64], tol: f64) -> bool {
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
}
