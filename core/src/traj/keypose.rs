//! PerAct-style keypose extraction from a demonstrated action sequence.
//!
//! SegDiff anchors every prediction at the next keypose (paper, "Segmented Trajectory
//! Modeling"): a frame where the gripper opens or closes, or where the end effector comes to
//! rest, plus the last frame of the demonstration (`a_{k_n} = a_T`). This module finds those
//! frames in a sequence of absolute [`Action`]s. Speeds are per control step (backward
//! differences), so thresholds scale with the control rate: at 20 Hz the default
//! 5e-4 m/step is 1 cm/s.
//!
//! The exact rule, in order:
//! 1. **Gripper toggles.** Frame `t >= 1` is a toggle when the gripper command crosses
//!    `gripper_threshold` between `t - 1` and `t` (`g[t-1] < thr <= g[t]` or the reverse).
//!    The keypose is `t`, the first frame with the new command, as in PerAct.
//! 2. **Stops.** Frame `t >= 1` is *stopped* when its linear step `|p_t - p_{t-1}|` is below
//!    `linear_speed_threshold`, its angular step (geodesic angle between `q_{t-1}` and
//!    `q_t`) is below `angular_speed_threshold`, and it is not a toggle frame. A stop is a
//!    maximal run of consecutive stopped frames. A run yields a keypose only if it is an
//!    *arrival*: the frame before it was moving. A run starting at frame 1 is the initial
//!    rest (frame 0 is `k_0`), and a run right after a toggle frame that was itself at rest
//!    is the wait after closing/opening the gripper in place, which the toggle keypose
//!    already marks; neither yields a keypose. An arrival yields one keypose: the **last
//!    frame of the run with the smallest normalised speed** `max(v / v_thr, w / w_thr)`.
//!    Why this frame: scripted experts approach a waypoint with a min-jerk profile and dwell there for two or more steps, so a stopped
//!    run is "slow tail of the approach, dwell at the waypoint, slow head of the departure".
//!    Its first and last frames are off the waypoint by up to a threshold's worth of motion;
//!    the dwell frames have speed exactly 0 and sit exactly on the waypoint, and the last of
//!    them is the pose held just before leaving, i.e. the end of the stop proper. For noisy
//!    (human) data the same rule picks the frame where motion is closest to zero.
//! 3. **Last frame.** `T - 1` is a keypose when `include_last` is set (the paper always
//!    includes it).
//! 4. **Cooldown.** Keyposes closer than `cooldown` steps conflict. Candidates are scanned in
//!    time order; on a conflict the one with the higher priority survives (last frame >
//!    gripper toggle > stop), and on equal priority the later one. A stop ending one step
//!    before the gripper closes at the same pose is thus absorbed into the toggle keypose,
//!    and a stop right before the end into the last frame (PerAct likewise drops the
//!    keypose just before the final one).
//!
//! Frame 0 is `k_0` (the start of the first segment) and never returned as a keypose, except
//! for a one-frame trajectory whose only frame is also the last one.

use serde::{Deserialize, Serialize};

use crate::action::Action;
use crate::error::CoreError;
use crate::rotation::quat_geodesic_distance;
use crate::traj::awe::{extract_waypoints_for_demo, AweConfig};

/// Thresholds of the keypose rule (see the module docs for the rule itself).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KeyposeConfig {
    /// A frame can be stopped only if the end effector moved less than this since the
    /// previous frame. Metres per control step; default 5e-4 (1 cm/s at 20 Hz).
    pub linear_speed_threshold: f32,
    /// A frame can be stopped only if the orientation turned less than this since the
    /// previous frame. Radians per control step; default 5e-3 (0.1 rad/s at 20 Hz).
    pub angular_speed_threshold: f32,
    /// The gripper command toggles when it crosses this value. Same unit as the action's
    /// gripper component (0 = open .. 1 = closed); default 0.5.
    pub gripper_threshold: f32,
    /// Minimum distance in control steps between consecutive keyposes; closer pairs are
    /// resolved by priority, then the later one wins. 1 disables the cooldown. Default 4.
    pub cooldown: usize,
    /// Include the last frame `T - 1` as the final keypose (the paper's `a_{k_n} = a_T`).
    /// Default true; without it the frames after the last detected keypose belong to no
    /// segment.
    pub include_last: bool,
    /// Which rule picks the keyposes: `peract` (default, the rule above) or `awe` (AWE
    /// waypoints, [`crate::traj::awe`], which need the observed end-effector poses; see
    /// [`keyposes_for_demo`]). Not serialised when `peract`, so configs that never name it
    /// keep their content hash.
    #[serde(skip_serializing_if = "KeyposeMethod::is_peract")]
    pub method: KeyposeMethod,
    /// AWE's error budget and selection, used when `method = "awe"`. Not serialised when it
    /// is the default (eps 0.005, dynamic programming).
    #[serde(skip_serializing_if = "is_default_awe")]
    pub awe: AweConfig,
}

/// Keypose selection rule of [`KeyposeConfig::method`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum KeyposeMethod {
    /// PerAct's heuristic: gripper toggles, velocity stops, the last frame.
    #[default]
    Peract,
    /// AWE's waypoints: the fewest frames whose piecewise-linear reconstruction of the
    /// observed path stays within `awe.eps`, plus every gripper change and the last frame.
    Awe,
}

impl KeyposeMethod {
    /// Accepted spellings, for error messages.
    pub const ACCEPTED: &'static str = "peract, awe";

    fn is_peract(&self) -> bool {
        *self == KeyposeMethod::Peract
    }
}

fn is_default_awe(c: &AweConfig) -> bool {
    *c == AweConfig::default()
}

/// The keyposes of demo `demo` by `cfg.method`: PerAct's rule on the actions, or AWE's
/// waypoints on the actions and the observed end-effector poses (`eef_pos`, `eef_quat`,
/// one per frame; unused by PerAct). Frame 0 is never returned (it is `k_0`); the last
/// frame always is when `include_last` (AWE always includes it).
pub fn keyposes_for_demo(
    demo: usize,
    actions: &[Action],
    eef_pos: &[[f32; 3]],
    eef_quat: &[[f32; 4]],
    cfg: &KeyposeConfig,
) -> Result<Vec<usize>, CoreError> {
    match cfg.method {
        KeyposeMethod::Peract => extract_keyposes(actions, cfg),
        KeyposeMethod::Awe => {
            let w = extract_waypoints_for_demo(demo, actions, eef_pos, eef_quat, &cfg.awe)?;
            Ok(w.into_iter().filter(|&k| k > 0).collect())
        }
    }
}

impl Default for KeyposeConfig {
    fn default() -> Self {
        KeyposeConfig {
            linear_speed_threshold: 5e-4,
            angular_speed_threshold: 5e-3,
            gripper_threshold: 0.5,
            cooldown: 4,
            include_last: true,
            method: KeyposeMethod::Peract,
            awe: AweConfig::default(),
        }
    }
}

impl KeyposeConfig {
    /// Checks every field, naming the first bad value.
    pub fn validate(&self) -> Result<(), CoreError> {
        let positive = |what: &str, v: f32| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(CoreError::Invalid {
                    what: format!("keypose {what}"),
                    value: v.to_string(),
                    accepted: "a finite value > 0".into(),
                })
            }
        };
        positive("linear_speed_threshold", self.linear_speed_threshold)?;
        positive("angular_speed_threshold", self.angular_speed_threshold)?;
        if !self.gripper_threshold.is_finite() {
            return Err(CoreError::Invalid {
                what: "keypose gripper_threshold".into(),
                value: self.gripper_threshold.to_string(),
                accepted: "a finite value (0.5 for a 0..1 gripper command)".into(),
            });
        }
        if self.cooldown == 0 {
            return Err(CoreError::Invalid {
                what: "keypose cooldown".into(),
                value: "0".into(),
                accepted: "an integer >= 1 (1 disables it)".into(),
            });
        }
        if self.method == KeyposeMethod::Awe {
            self.awe.validate()?;
        }
        Ok(())
    }
}

/// Why a frame is a keypose. Ordered by priority in cooldown conflicts (later variants win).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KeyposeKind {
    /// The end effector came to rest (end of a stopped run).
    Stop,
    /// The gripper command crossed the threshold at this frame.
    GripperToggle,
    /// The last frame of the trajectory.
    Last,
}

/// One extracted keypose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Keypose {
    /// Frame index into the action sequence.
    pub index: usize,
    /// The rule that produced it.
    pub kind: KeyposeKind,
}

/// Keypose frame indices of `actions`: sorted, unique, never 0 (unless `T == 1`), and ending
/// at `T - 1` when `cfg.include_last` is set. See the module docs for the rule.
///
/// Errors on an empty trajectory, an invalid config, and non-finite or zero quaternions
/// (naming the frame).
pub fn extract_keyposes(actions: &[Action], cfg: &KeyposeConfig) -> Result<Vec<usize>, CoreError> {
    Ok(extract_keyposes_detailed(actions, cfg)?
        .into_iter()
        .map(|k| k.index)
        .collect())
}

/// Like [`extract_keyposes`], also saying which rule produced each keypose.
pub fn extract_keyposes_detailed(
    actions: &[Action],
    cfg: &KeyposeConfig,
) -> Result<Vec<Keypose>, CoreError> {
    cfg.validate()?;
    let n = actions.len();
    if n == 0 {
        return Err(CoreError::Trajectory(
            "keypose extraction needs at least one action, got an empty trajectory".into(),
        ));
    }
    for (t, a) in actions.iter().enumerate() {
        if let Some(i) = a.0.iter().position(|v| !v.is_finite()) {
            return Err(CoreError::Trajectory(format!(
                "keypose extraction: action {t} component {i} is not finite ({})",
                a.0[i]
            )));
        }
        let q = a.quat();
        if q.iter().all(|&v| v == 0.0) {
            return Err(CoreError::Trajectory(format!(
                "keypose extraction: action {t} has a zero quaternion"
            )));
        }
    }

    let thr = cfg.gripper_threshold;
    let closed = |t: usize| actions[t].gripper() >= thr;
    // Per-frame backward steps; frame 0 has none (speed 0, never a toggle).
    let mut lin = vec![0.0f64; n];
    let mut ang = vec![0.0f64; n];
    let mut toggle = vec![false; n];
    for t in 1..n {
        let (p0, p1) = (actions[t - 1].pos(), actions[t].pos());
        lin[t] = ((p1[0] as f64 - p0[0] as f64).powi(2)
            + (p1[1] as f64 - p0[1] as f64).powi(2)
            + (p1[2] as f64 - p0[2] as f64).powi(2))
        .sqrt();
        ang[t] = quat_geodesic_distance(to_f64(actions[t - 1].quat()), to_f64(actions[t].quat()));
        toggle[t] = closed(t) != closed(t - 1);
    }
    let (vt, wt) = (
        cfg.linear_speed_threshold as f64,
        cfg.angular_speed_threshold as f64,
    );
    let at_rest = |t: usize| t >= 1 && lin[t] < vt && ang[t] < wt;
    let stopped = |t: usize| at_rest(t) && !toggle[t];
    let score = |t: usize| (lin[t] / vt).max(ang[t] / wt);

    let mut candidates: Vec<Keypose> = Vec::new();
    let mut t = 1;
    while t < n {
        if toggle[t] {
            candidates.push(Keypose {
                index: t,
                kind: KeyposeKind::GripperToggle,
            });
            t += 1;
            continue;
        }
        if !stopped(t) {
            t += 1;
            continue;
        }
        let start = t;
        let mut end = t;
        while end + 1 < n && stopped(end + 1) {
            end += 1;
        }
        // Frame `start - 1` is not stopped (the run is maximal): it is moving, a toggle, or
        // frame 0. Only after motion is this an arrival; after frame 0 it is the initial
        // rest, after a toggle at rest it continues the toggle's stop.
        let arrival = start >= 2 && !at_rest(start - 1);
        if arrival {
            let mut best = start;
            for f in start..=end {
                // `<=`: on ties (a dwell at speed 0) the latest frame wins.
                if score(f) <= score(best) {
                    best = f;
                }
            }
            candidates.push(Keypose {
                index: best,
                kind: KeyposeKind::Stop,
            });
        }
        t = end + 1;
    }
    if cfg.include_last {
        match candidates.last_mut() {
            Some(k) if k.index == n - 1 => k.kind = KeyposeKind::Last,
            _ => candidates.push(Keypose {
                index: n - 1,
                kind: KeyposeKind::Last,
            }),
        }
    }

    let mut kept: Vec<Keypose> = Vec::with_capacity(candidates.len());
    for c in candidates {
        match kept.last_mut() {
            Some(prev) if c.index - prev.index < cfg.cooldown => {
                if c.kind >= prev.kind {
                    *prev = c;
                }
            }
            _ => kept.push(c),
        }
    }
    Ok(kept)
}

fn to_f64(q: [f32; 4]) -> [f64; 4] {
    [q[0] as f64, q[1] as f64, q[2] as f64, q[3] as f64]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn act(x: f32, g: f32) -> Action {
        Action::new([x, 0.2, 0.3], [0.0, 0.0, 0.0, 1.0], g)
    }

    /// Min-jerk position from `a` to `b` over `steps` steps (excluding the start frame).
    fn min_jerk(a: f32, b: f32, steps: usize, g: f32, out: &mut Vec<Action>) {
        for k in 1..=steps {
            let s = k as f64 / steps as f64;
            let m = 10.0 * s.powi(3) - 15.0 * s.powi(4) + 6.0 * s.powi(5);
            out.push(act((a as f64 + (b - a) as f64 * m) as f32, g));
        }
    }

    fn dwell(x: f32, g: f32, steps: usize, out: &mut Vec<Action>) {
        for _ in 0..steps {
            out.push(act(x, g));
        }
    }

    /// Start at 0, move to 0.2 and stop (dwell 3), close the gripper there, move to 0.5,
    /// stop (dwell 2), move to 0.6 and end.
    fn synthetic() -> (Vec<Action>, Vec<usize>) {
        let mut a = vec![act(0.0, 0.0)];
        min_jerk(0.0, 0.2, 20, 0.0, &mut a); // frames 1..=20, arrives at 20
        dwell(0.2, 0.0, 3, &mut a); // 21, 22, 23
        dwell(0.2, 1.0, 1, &mut a); // 24: toggle
        min_jerk(0.2, 0.5, 25, 1.0, &mut a); // 25..=49, arrives at 49
        dwell(0.5, 1.0, 2, &mut a); // 50, 51
        min_jerk(0.5, 0.6, 15, 1.0, &mut a); // 52..=66
                                             // Stop at 0.2: the run is 20..=23 (frame 20 is the slow last approach step), its
                                             // zero-speed frames 21..=23, so 23; the toggle at 24 is within the cooldown and
                                             // wins. Frame 25 (slow first departure step) continues the toggle's rest: no stop.
                                             // Stop at 0.5: run 49..=52, zero-speed frames 50, 51 -> 51. Last frame 66.
        (a, vec![24, 51, 66])
    }

    #[test]
    fn two_stops_and_a_toggle_give_exact_indices() {
        let (a, expected) = synthetic();
        let cfg = KeyposeConfig::default();
        let k = extract_keyposes_detailed(&a, &cfg).unwrap();
        let idx: Vec<usize> = k.iter().map(|k| k.index).collect();
        assert_eq!(idx, expected);
        assert_eq!(
            k.iter().map(|k| k.kind).collect::<Vec<_>>(),
            vec![
                KeyposeKind::GripperToggle,
                KeyposeKind::Stop,
                KeyposeKind::Last
            ]
        );
        // The stop keypose sits exactly on the waypoint.
        assert_eq!(a[51].pos()[0], 0.5);
        // Without cooldown the stop before the toggle survives, at the end of its dwell.
        let cfg1 = KeyposeConfig { cooldown: 1, ..cfg };
        assert_eq!(extract_keyposes(&a, &cfg1).unwrap(), vec![23, 24, 51, 66]);
        // Without the last frame: 66 is still found, as the arrival of the final stop;
        // cut mid-motion, the end is a keypose only when include_last is set.
        let cfg2 = KeyposeConfig {
            include_last: false,
            ..cfg
        };
        assert_eq!(extract_keyposes(&a, &cfg2).unwrap(), vec![24, 51, 66]);
        assert_eq!(extract_keyposes(&a[..60], &cfg2).unwrap(), vec![24, 51]);
        assert_eq!(extract_keyposes(&a[..60], &cfg).unwrap(), vec![24, 51, 59]);
    }

    #[test]
    fn initial_rest_and_final_stop() {
        // Rest for 3 frames, move, dwell 4 frames at the end.
        let mut a = vec![act(0.0, 0.0); 3];
        min_jerk(0.0, 0.3, 20, 0.0, &mut a); // 3..=22
        dwell(0.3, 0.0, 4, &mut a); // 23..=26
        let k = extract_keyposes(&a, &KeyposeConfig::default()).unwrap();
        // The initial rest yields nothing; the final stop merges into the last frame.
        assert_eq!(k, vec![26]);
        assert_eq!(
            extract_keyposes(&a[..1], &KeyposeConfig::default()).unwrap(),
            vec![0]
        );
    }

    #[test]
    fn rotation_only_motion_is_not_a_stop() {
        // Position fixed, turning 0.05 rad per step, then holding for 3 steps, then turning.
        let mut a = Vec::new();
        let mut angle = 0.0f32;
        let push = |angle: f32, a: &mut Vec<Action>| {
            a.push(Action::new(
                [0.1, 0.1, 0.1],
                [0.0, 0.0, (angle / 2.0).sin(), (angle / 2.0).cos()],
                0.0,
            ))
        };
        for _ in 0..10 {
            push(angle, &mut a);
            angle += 0.05;
        }
        for _ in 0..3 {
            push(angle, &mut a);
        }
        for _ in 0..10 {
            angle += 0.05;
            push(angle, &mut a);
        }
        // frames 0..=9 turning, 10..=12 hold (frame 10 is the arrival, speed 0.05), 13.. turn
        let k = extract_keyposes(&a, &KeyposeConfig::default()).unwrap();
        assert_eq!(k, vec![12, 22]);
    }

    #[test]
    fn errors_name_the_problem() {
        assert!(extract_keyposes(&[], &KeyposeConfig::default()).is_err());
        let bad = KeyposeConfig {
            linear_speed_threshold: -1.0,
            ..Default::default()
        };
        let e = bad.validate().unwrap_err().to_string();
        assert!(
            e.contains("linear_speed_threshold") && e.contains("-1"),
            "{e}"
        );
        let e = KeyposeConfig {
            cooldown: 0,
            ..Default::default()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("cooldown"), "{e}");
        let mut a = vec![act(0.0, 0.0); 3];
        a[1].0[2] = f32::NAN;
        let e = extract_keyposes(&a, &KeyposeConfig::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("action 1 component 2"), "{e}");
        let cfg: Result<KeyposeConfig, _> = serde_json::from_str(r#"{"cooldown": 2, "bogus": 1}"#);
        assert!(cfg.is_err());
        let cfg: KeyposeConfig = serde_json::from_str(r#"{"cooldown": 2}"#).unwrap();
        assert_eq!(cfg.cooldown, 2);
        assert_eq!(cfg.gripper_threshold, 0.5);
    }

    #[test]
    fn awe_method_round_trips_and_peract_serialises_as_before() {
        let c = KeyposeConfig::default();
        let j = serde_json::to_value(c).unwrap();
        assert!(j.get("method").is_none() && j.get("awe").is_none(), "{j}");
        let awe: KeyposeConfig =
            serde_json::from_value(serde_json::json!({"method": "awe", "awe": {"eps": 0.01}}))
                .unwrap();
        assert_eq!(awe.method, KeyposeMethod::Awe);
        assert_eq!(awe.awe.eps, 0.01);
        let bad: KeyposeConfig =
            serde_json::from_value(serde_json::json!({"method": "awe", "awe": {"eps": -1.0}}))
                .unwrap();
        assert!(bad.validate().unwrap_err().to_string().contains("-1"));
        assert!(
            serde_json::from_value::<KeyposeConfig>(serde_json::json!({"method": "x"})).is_err()
        );
    }

    #[test]
    fn awe_keyposes_of_a_demo_end_at_the_last_frame_and_skip_frame_zero() {
        // Straight line along x then a turn along y, gripper closing at the end.
        let mut actions = Vec::new();
        let mut pos = Vec::new();
        for t in 0..20 {
            let p = if t < 10 {
                [0.01 * t as f32, 0.0, 0.1]
            } else {
                [0.09, 0.01 * (t - 9) as f32, 0.1]
            };
            actions.push(Action::new(
                p,
                [0.0, 0.0, 0.0, 1.0],
                if t >= 18 { 1.0 } else { 0.0 },
            ));
            pos.push(p);
        }
        let quat = vec![[0.0, 0.0, 0.0, 1.0]; 20];
        let cfg = KeyposeConfig {
            method: KeyposeMethod::Awe,
            ..Default::default()
        };
        let k = keyposes_for_demo(0, &actions, &pos, &quat, &cfg).unwrap();
        assert_eq!(*k.last().unwrap(), 19);
        assert!(k.contains(&17), "frame before the gripper change: {k:?}");
        assert!(k.contains(&9), "the corner: {k:?}");
        assert!(!k.contains(&0));
        let p = keyposes_for_demo(0, &actions, &[], &[], &KeyposeConfig::default()).unwrap();
        assert_eq!(
            p,
            extract_keyposes(&actions, &KeyposeConfig::default()).unwrap()
        );
    }
}
