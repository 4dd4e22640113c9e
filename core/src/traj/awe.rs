//! AWE waypoint selection: the Automatic Waypoint Extraction of Shi, Sharma, Zhao and Finn,
//! "Waypoint-Based Imitation Learning for Robotic Manipulation" (CoRL 2023), which the
//! SegDiff paper compares against on RoboMimic. AWE replaces a demonstration by the fewest
//! frames ("waypoints") such that piecewise-linear interpolation between their poses
//! reconstructs the observed end-effector path to within an error budget `eps`, then trains
//! an unchanged policy on actions relabelled to the next waypoint. This module holds the
//! selection (the authors' default dynamic programme and their greedy variant), the error it
//! bounds, and the relabelling; the facts about the authors' code it follows are collected in
//! `shared/research/baselines.md`, section 1.
//!
//! # Conventions
//!
//! - **Error of a waypoint set.** Frame 0 is always the start of the first segment (it is
//!   prepended, never counted). For consecutive waypoints `(a, b)` and every frame `j` with
//!   `a <= j < b` (the end frame belongs to the next segment; the last frame `T - 1` is never
//!   measured, it is the final waypoint itself):
//!   - position error: distance from the **observed** `eef_pos[j]` to the 3-D segment between
//!     the **commanded** positions `actions[a].pos()` and `actions[b].pos()`, projection
//!     clamped to `[0, 1]` (geometric, not time-parameterised);
//!   - rotation error: geodesic angle between the **observed** `eef_quat[j]` and
//!     `slerp(eef_quat[a], eef_quat[b], (j - a) / (b - a))`, the slerp also between
//!     **observed** orientations (time-parameterised). Our issue's spec said commanded
//!     quaternions here; the authors' code uses the observed ones, so this module does too.
//!     The commanded orientation is therefore not used at all;
//!   - frame error = position + rotation (metres plus radians, unweighted, as the authors);
//!     the trajectory error is the maximum over frames. The gripper is not part of it.
//! - **Budget.** A set meets the budget when its error is strictly below `eps` (the authors
//!   test `err < eps`). If even every frame as a waypoint does not (the end effector lags its
//!   commands by more than `eps` somewhere), the selection returns every frame.
//! - **Forced waypoints.** The last frame and the frame *before* each gripper-command change.
//!   A change is a crossing of [`GRIPPER_THRESHOLD`] (0.5, the middle of our 0..1 command);
//!   the authors compare raw values with `!=`, which is the same for the binary commands of
//!   scripted and RoboMimic demonstrations but would force every frame of an analogue one.
//!   The greedy variant starts, as the authors', from the frames on *both* sides of each
//!   change.
//! - **Dynamic programme.** Exact: the fewest waypoints, all forced ones included, whose
//!   error meets the budget. The authors' loop checks a window `[k, i]` but chains it to the
//!   best solution ending at `k - 1`, so the step `k - 1 -> k` is never measured and its
//!   results can exceed the budget; it also never measures frame 0, and a segment whose
//!   commanded end positions coincide gives it a NaN error (division by zero), i.e. is always
//!   rejected. Here every chain is measured exactly as [`waypoint_error`] defines, and a
//!   zero-length position segment measures the distance to its point. Ties (several minimal
//!   sets) go, as in the authors' ascending scan, to the earliest predecessor of each
//!   waypoint, taken from the end.
//! - **Relabelling** ([`waypoint_label_indices`]): waypoints are shifted by +1 except the
//!   last, clamped to the episode; the label of step `t` is the action of the first shifted
//!   waypoint **strictly after** `t`, and steps at or after the last one keep their own
//!   action (the authors overwrite each run of steps up to a waypoint with that waypoint's
//!   action, the waypoint's own step going to the next run).

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::action::Action;
use crate::error::CoreError;
use crate::rotation::{quat_geodesic_distance, quat_normalize, quat_slerp};

/// Gripper commands at or above this value count as closed when looking for command
/// changes (the middle of the 0 = open .. 1 = closed range of [`Action::gripper`]).
pub const GRIPPER_THRESHOLD: f32 = 0.5;

/// Which search picks the waypoints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AweSelection {
    /// Dynamic programming: the fewest waypoints meeting the budget (the authors' default).
    #[default]
    Dp,
    /// Greedy: add the worst-reconstructed frame until the budget is met. Faster in theory,
    /// never fewer waypoints than `Dp`.
    Greedy,
}

/// Settings of the AWE waypoint selection.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AweConfig {
    /// Reconstruction budget in metres + radians (see the module docs for the error). The
    /// authors ran RoboMimic with 0.005 (the default here); their code default is 0.01.
    /// Their rule of thumb: pick it so that about one frame in eight becomes a waypoint.
    pub eps: f64,
    /// Selection algorithm.
    pub method: AweSelection,
}

impl Default for AweConfig {
    fn default() -> Self {
        AweConfig {
            eps: 0.005,
            method: AweSelection::Dp,
        }
    }
}

impl AweConfig {
    /// Checks the budget, naming the bad value.
    pub fn validate(&self) -> Result<(), CoreError> {
        self.validate_in(None)
    }

    fn validate_in(&self, demo: Option<usize>) -> Result<(), CoreError> {
        if self.eps.is_finite() && self.eps > 0.0 {
            return Ok(());
        }
        Err(CoreError::Invalid {
            what: match demo {
                Some(d) => format!("AWE eps (demo {d})"),
                None => "AWE eps".into(),
            },
            value: self.eps.to_string(),
            accepted: "a finite value > 0, in metres + radians (the AWE authors used 0.005 on \
                       RoboMimic; 0.01 is their code default)"
                .into(),
        })
    }
}

/// The selected waypoints of one demonstration and what they achieve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AweOutcome {
    /// Frame indices, sorted and unique, always ending at `T - 1`. Frame 0 (the implicit
    /// start) appears only when it is forced (the gripper command changes after it).
    pub waypoints: Vec<usize>,
    /// Trajectory error of `waypoints` (metres + radians).
    pub error: f64,
    /// Whether `error < eps`. False only when even every frame as a waypoint misses the
    /// budget; `waypoints` is then every frame.
    pub budget_met: bool,
}

/// AWE waypoints of one demonstration (see the module docs for the rule).
///
/// `actions` are the absolute commanded actions, `eef_pos` and `eef_quat` (xyzw) the
/// observed end-effector poses, one per frame. Errors on an invalid `cfg`, fewer than two
/// frames, lengths that differ, and non-finite values or zero quaternions (naming the frame).
pub fn extract_waypoints(
    actions: &[Action],
    eef_pos: &[[f32; 3]],
    eef_quat: &[[f32; 4]],
    cfg: &AweConfig,
) -> Result<Vec<usize>, CoreError> {
    Ok(extract_waypoints_detailed(None, actions, eef_pos, eef_quat, cfg)?.waypoints)
}

/// Like [`extract_waypoints`], with the demonstration's index in every error message.
pub fn extract_waypoints_for_demo(
    demo: usize,
    actions: &[Action],
    eef_pos: &[[f32; 3]],
    eef_quat: &[[f32; 4]],
    cfg: &AweConfig,
) -> Result<Vec<usize>, CoreError> {
    Ok(extract_waypoints_detailed(Some(demo), actions, eef_pos, eef_quat, cfg)?.waypoints)
}

/// Like [`extract_waypoints`], also returning the achieved error and whether the budget was
/// met; `demo`, when given, is named in error messages.
pub fn extract_waypoints_detailed(
    demo: Option<usize>,
    actions: &[Action],
    eef_pos: &[[f32; 3]],
    eef_quat: &[[f32; 4]],
    cfg: &AweConfig,
) -> Result<AweOutcome, CoreError> {
    cfg.validate_in(demo)?;
    let track = Track::new(demo, actions, eef_pos, eef_quat)?;
    let n = track.len();
    let eps = cfg.eps;
    let closed: Vec<bool> = actions
        .iter()
        .map(|a| a.gripper() >= GRIPPER_THRESHOLD)
        .collect();
    let changes: Vec<usize> = (0..n - 1).filter(|&i| closed[i] != closed[i + 1]).collect();

    // With every frame a waypoint, frame j is measured against the step j -> j + 1 alone,
    // i.e. this is the tracking lag. When even that misses the budget the authors keep every
    // frame, and so do we (a longer chord could pass closer to a lagging frame, but matching
    // their fallback keeps waypoint counts comparable).
    let all_ok = (0..n - 1).all(|j| track.segment_ok(j, j + 1, eps));
    let mut waypoints = if !all_ok {
        let mut w: Vec<usize> = (1..n).collect();
        if changes.first() == Some(&0) {
            w.insert(0, 0);
        }
        w
    } else {
        match cfg.method {
            AweSelection::Dp => {
                let mut forced = vec![false; n];
                forced[n - 1] = true;
                for &i in &changes {
                    forced[i] = true;
                }
                select_dp(&track, &forced, eps)
            }
            AweSelection::Greedy => {
                let mut seed = vec![n - 1];
                for &i in &changes {
                    seed.push(i);
                    seed.push(i + 1);
                }
                select_greedy(&track, &seed, eps)
            }
        }
    };
    waypoints.sort_unstable();
    waypoints.dedup();
    let error = track.max_error(&waypoints);
    Ok(AweOutcome {
        budget_met: error < eps,
        waypoints,
        error,
    })
}

/// The waypoints every AWE selection keeps: the frame before each gripper-command change
/// (a crossing of [`GRIPPER_THRESHOLD`] between `t` and `t + 1`) and the last frame. Sorted
/// and unique; empty for an empty trajectory.
pub fn forced_waypoints(actions: &[Action]) -> Vec<usize> {
    let n = actions.len();
    if n == 0 {
        return Vec::new();
    }
    let closed = |t: usize| actions[t].gripper() >= GRIPPER_THRESHOLD;
    let mut f: Vec<usize> = (0..n - 1).filter(|&t| closed(t) != closed(t + 1)).collect();
    if f.last() != Some(&(n - 1)) {
        f.push(n - 1);
    }
    f
}

/// Trajectory error (metres + radians) of reconstructing the observed poses from
/// `waypoints`: the maximum of [`waypoint_frame_errors`].
///
/// `waypoints` must be strictly increasing, within the trajectory and end at `T - 1`; frame 0
/// is prepended when missing.
pub fn waypoint_error(
    actions: &[Action],
    eef_pos: &[[f32; 3]],
    eef_quat: &[[f32; 4]],
    waypoints: &[usize],
) -> Result<f64, CoreError> {
    Ok(
        waypoint_frame_errors(actions, eef_pos, eef_quat, waypoints)?
            .into_iter()
            .fold(0.0, f64::max),
    )
}

/// Per-frame reconstruction error (metres + radians) of `waypoints`, one value per frame; the
/// last frame, which is never measured, gets 0. See [`waypoint_error`] for the requirements
/// on `waypoints`.
pub fn waypoint_frame_errors(
    actions: &[Action],
    eef_pos: &[[f32; 3]],
    eef_quat: &[[f32; 4]],
    waypoints: &[usize],
) -> Result<Vec<f64>, CoreError> {
    let track = Track::new(None, actions, eef_pos, eef_quat)?;
    let n = track.len();
    check_waypoints(waypoints, n)?;
    if waypoints.last() != Some(&(n - 1)) {
        return Err(CoreError::Trajectory(format!(
            "AWE waypoints must end at the last frame {}, got {waypoints:?}",
            n - 1
        )));
    }
    let mut errors = vec![0.0; n];
    let mut start = 0;
    for &w in waypoints {
        track.segment_errors(start, w, &mut errors);
        start = w;
    }
    Ok(errors)
}

/// The AWE authors' waypoint shift: every waypoint but the last moves one frame later
/// (clamped to `len - 1`), so that a label reaches the frame *after* a waypoint, e.g. the
/// first frame with the new gripper command. Sorted and unique.
pub fn shift_waypoints(waypoints: &[usize], len: usize) -> Vec<usize> {
    let last = len.saturating_sub(1);
    let k = waypoints.len();
    let mut s: Vec<usize> = waypoints
        .iter()
        .enumerate()
        .map(|(i, &w)| if i + 1 < k { w + 1 } else { w }.min(last))
        .collect();
    s.sort_unstable();
    s.dedup();
    s
}

/// For every step `t` of a `len`-frame demonstration, the frame whose action becomes the
/// training label at `t` under AWE's relabelling: the first waypoint **strictly after** `t`
/// after [`shift_waypoints`], or `t` itself at and after the last (shifted) waypoint.
///
/// `waypoints` as selected (not yet shifted): non-empty, strictly increasing, below `len`.
pub fn waypoint_label_indices(waypoints: &[usize], len: usize) -> Result<Vec<usize>, CoreError> {
    if len == 0 {
        return Err(CoreError::Trajectory(
            "AWE relabelling needs at least one frame, got an empty demonstration".into(),
        ));
    }
    check_waypoints(waypoints, len)?;
    let shifted = shift_waypoints(waypoints, len);
    let mut labels = Vec::with_capacity(len);
    let mut next = 0; // index into `shifted` of the first waypoint > t
    for t in 0..len {
        while next < shifted.len() && shifted[next] <= t {
            next += 1;
        }
        labels.push(shifted.get(next).copied().unwrap_or(t));
    }
    Ok(labels)
}

/// `actions` relabelled for AWE training: step `t` gets `actions[waypoint_label_indices[t]]`.
pub fn relabel_to_waypoints(
    actions: &[Action],
    waypoints: &[usize],
) -> Result<Vec<Action>, CoreError> {
    Ok(waypoint_label_indices(waypoints, actions.len())?
        .into_iter()
        .map(|i| actions[i])
        .collect())
}

/// Waypoint counts over one or more demonstrations, for logging the waypoint:frame ratio
/// (the authors aim for about 1:8).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct AweSummary {
    /// Demonstrations added.
    pub demos: usize,
    /// Frames over all of them.
    pub frames: usize,
    /// Waypoints over all of them.
    pub waypoints: usize,
}

impl AweSummary {
    /// Summary of one demonstration of `frames` frames.
    pub fn of_demo(waypoints: &[usize], frames: usize) -> Self {
        AweSummary {
            demos: 1,
            frames,
            waypoints: waypoints.len(),
        }
    }

    /// Adds one demonstration.
    pub fn add(&mut self, waypoints: &[usize], frames: usize) {
        self.demos += 1;
        self.frames += frames;
        self.waypoints += waypoints.len();
    }

    /// Waypoints per frame (0 when there are no frames).
    pub fn waypoints_per_frame(&self) -> f64 {
        if self.frames == 0 {
            0.0
        } else {
            self.waypoints as f64 / self.frames as f64
        }
    }

    /// Frames per waypoint: the `N` of a `1:N` ratio (infinite without waypoints).
    pub fn frames_per_waypoint(&self) -> f64 {
        if self.waypoints == 0 {
            f64::INFINITY
        } else {
            self.frames as f64 / self.waypoints as f64
        }
    }
}

impl fmt::Display for AweSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} waypoints / {} frames over {} demos (1:{:.1})",
            self.waypoints,
            self.frames,
            self.demos,
            self.frames_per_waypoint()
        )
    }
}

/// Waypoint indices must be strictly increasing and inside the trajectory.
fn check_waypoints(waypoints: &[usize], len: usize) -> Result<(), CoreError> {
    if waypoints.is_empty() {
        return Err(CoreError::Trajectory(
            "AWE waypoints: got an empty list (at least the last frame is a waypoint)".into(),
        ));
    }
    for (i, &w) in waypoints.iter().enumerate() {
        if w >= len {
            return Err(CoreError::Trajectory(format!(
                "AWE waypoint {i} is frame {w}, outside the {len}-frame demonstration \
                 (accepted: 0..={})",
                len - 1
            )));
        }
        if i > 0 && w <= waypoints[i - 1] {
            return Err(CoreError::Trajectory(format!(
                "AWE waypoints must be strictly increasing, got {} then {w} at position {i}",
                waypoints[i - 1]
            )));
        }
    }
    Ok(())
}

/// Validated demonstration in f64: commanded positions, observed positions, observed unit
/// quaternions.
struct Track {
    cmd: Vec<[f64; 3]>,
    pos: Vec<[f64; 3]>,
    quat: Vec<[f64; 4]>,
}

impl Track {
    fn new(
        demo: Option<usize>,
        actions: &[Action],
        eef_pos: &[[f32; 3]],
        eef_quat: &[[f32; 4]],
    ) -> Result<Self, CoreError> {
        let at = match demo {
            Some(d) => format!("AWE demo {d}"),
            None => "AWE".to_string(),
        };
        let n = actions.len();
        if n != eef_pos.len() || n != eef_quat.len() {
            return Err(CoreError::Trajectory(format!(
                "{at}: lengths differ: {n} actions, {} eef_pos, {} eef_quat (accepted: one of \
                 each per frame)",
                eef_pos.len(),
                eef_quat.len()
            )));
        }
        if n < 2 {
            return Err(CoreError::Trajectory(format!(
                "{at}: needs at least 2 frames, got {n} (a waypoint segment spans two frames)"
            )));
        }
        let not_finite = |what: &str, t: usize, i: usize, v: f32| {
            CoreError::Trajectory(format!(
                "{at}: {what} at frame {t} component {i} is {v} (accepted: finite values)"
            ))
        };
        let mut track = Track {
            cmd: Vec::with_capacity(n),
            pos: Vec::with_capacity(n),
            quat: Vec::with_capacity(n),
        };
        for t in 0..n {
            if let Some(i) = actions[t].0.iter().position(|v| !v.is_finite()) {
                return Err(not_finite("action", t, i, actions[t].0[i]));
            }
            if let Some(i) = eef_pos[t].iter().position(|v| !v.is_finite()) {
                return Err(not_finite("eef_pos", t, i, eef_pos[t][i]));
            }
            if let Some(i) = eef_quat[t].iter().position(|v| !v.is_finite()) {
                return Err(not_finite("eef_quat", t, i, eef_quat[t][i]));
            }
            let q = eef_quat[t].map(f64::from);
            // Observed quaternions are unit up to f32 rounding; normalising keeps the slerp
            // and the angle exact, and rejects an all-zero one (not a rotation).
            let q = quat_normalize(q).map_err(|_| {
                CoreError::Trajectory(format!(
                    "{at}: eef_quat at frame {t} is {:?} (accepted: a non-zero quaternion, xyzw)",
                    eef_quat[t]
                ))
            })?;
            track.cmd.push(actions[t].pos().map(f64::from));
            track.pos.push(eef_pos[t].map(f64::from));
            track.quat.push(q);
        }
        Ok(track)
    }

    fn len(&self) -> usize {
        self.pos.len()
    }

    /// Position error of frame `j` against the commanded segment `a -> b`.
    fn pos_error(&self, a: usize, b: usize, j: usize) -> f64 {
        let (s, e, p) = (self.cmd[a], self.cmd[b], self.pos[j]);
        let d = [e[0] - s[0], e[1] - s[1], e[2] - s[2]];
        let v = [p[0] - s[0], p[1] - s[1], p[2] - s[2]];
        let dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
        // A zero-length segment (the command did not move) is its start point.
        let u = if dd > 0.0 {
            ((v[0] * d[0] + v[1] * d[1] + v[2] * d[2]) / dd).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let r = [v[0] - u * d[0], v[1] - u * d[1], v[2] - u * d[2]];
        (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt()
    }

    /// Rotation error of frame `j` against the observed orientations slerped from `a` to `b`.
    fn rot_error(&self, a: usize, b: usize, j: usize) -> f64 {
        let s = (j - a) as f64 / (b - a) as f64;
        quat_geodesic_distance(quat_slerp(self.quat[a], self.quat[b], s), self.quat[j])
    }

    /// Whether every frame of segment `a -> b` (`a < b`) has error below `eps`.
    fn segment_ok(&self, a: usize, b: usize, eps: f64) -> bool {
        let ok = |j: usize| {
            // The position term is cheap; the rotation term is only needed when it leaves
            // room under the budget.
            let p = self.pos_error(a, b, j);
            p < eps && p + self.rot_error(a, b, j) < eps
        };
        // Most rejected segments are long chords that leave the path somewhere in the
        // middle: probe a coarse grid first so that they fail after a few frames.
        let len = b - a;
        let stride = (len / 8).max(1);
        if stride > 1 && !(a..b).step_by(stride).all(ok) {
            return false;
        }
        (a..b).all(|j| (stride > 1 && (j - a).is_multiple_of(stride)) || ok(j))
    }

    /// Writes the errors of frames `a..b` of segment `a -> b` into `out` (nothing if `a == b`).
    fn segment_errors(&self, a: usize, b: usize, out: &mut [f64]) {
        for (j, o) in out.iter_mut().enumerate().take(b).skip(a) {
            *o = self.pos_error(a, b, j) + self.rot_error(a, b, j);
        }
    }

    /// Trajectory error of sorted, unique `waypoints` ending at the last frame.
    fn max_error(&self, waypoints: &[usize]) -> f64 {
        let mut errors = vec![0.0; self.len()];
        let mut start = 0;
        for &w in waypoints {
            self.segment_errors(start, w, &mut errors);
            start = w;
        }
        errors.into_iter().fold(0.0, f64::max)
    }
}

/// Exact minimum-waypoint chain from frame 0 to the last frame through every forced frame,
/// each segment below `eps`. Requires every one-step segment to be below `eps` (checked by
/// the caller), so a chain always exists.
fn select_dp(track: &Track, forced: &[bool], eps: f64) -> Vec<usize> {
    let n = track.len();
    // count[i]: fewest waypoints of a valid chain 0 -> .. -> i (frame 0 not counted);
    // pred[i]: the waypoint before i in that chain.
    let mut count = vec![usize::MAX; n];
    let mut pred = vec![0usize; n];
    count[0] = 0;
    let mut lo = 0; // last forced frame before i: no segment may jump over it
    let mut order: Vec<usize> = Vec::with_capacity(n);
    for i in 1..n {
        if forced[i - 1] {
            lo = i - 1;
        }
        // Try predecessors cheapest first, and among equally cheap the earliest (the
        // authors' ascending scan): the first valid segment is then the optimum and the
        // search stops there; the invalid long chords tried before it usually fail on the
        // coarse probe of `segment_ok` after a few frames.
        order.clear();
        order.extend((lo..i).filter(|&k| count[k] != usize::MAX));
        order.sort_unstable_by_key(|&k| (count[k], k));
        if let Some(&k) = order.iter().find(|&&k| track.segment_ok(k, i, eps)) {
            count[i] = count[k] + 1;
            pred[i] = k;
        }
    }
    if count[n - 1] == usize::MAX {
        // Unreachable when every one-step segment is valid; fall back to every frame.
        return (1..n).collect();
    }
    let mut chain = Vec::with_capacity(count[n - 1] + 1);
    let mut i = n - 1;
    while i > 0 {
        chain.push(i);
        i = pred[i];
    }
    if forced[0] {
        chain.push(0);
    }
    chain.reverse();
    chain
}

/// The authors' greedy selection: starting from `seed`, add the non-waypoint frame with the
/// largest error until the trajectory error is below `eps` (or no frame is left).
fn select_greedy(track: &Track, seed: &[usize], eps: f64) -> Vec<usize> {
    let n = track.len();
    let mut is_wp = vec![false; n];
    for &s in seed {
        is_wp[s] = true;
    }
    // Frame 0 is the implicit start: adding it would change nothing, so it is never a
    // candidate (the authors' loop can pick it and stall).
    let candidate = |is_wp: &[bool], j: usize| j > 0 && !is_wp[j];
    let mut errors = vec![0.0; n];
    let mut start = 0;
    for w in (1..n).filter(|&w| is_wp[w]) {
        track.segment_errors(start, w, &mut errors);
        start = w;
    }
    loop {
        let worst = errors.iter().copied().fold(0.0, f64::max);
        if worst < eps {
            break;
        }
        // First maximum among candidates, as `argmax` would pick.
        let mut pick: Option<usize> = None;
        for j in 0..n {
            if candidate(&is_wp, j) && pick.is_none_or(|p| errors[j] > errors[p]) {
                pick = Some(j);
            }
        }
        let Some(j) = pick else { break };
        is_wp[j] = true;
        // Only the segment that `j` splits changes.
        let a = (0..j).rev().find(|&k| k == 0 || is_wp[k]).unwrap_or(0);
        let b = (j + 1..n).find(|&k| is_wp[k]).unwrap_or(n - 1);
        track.segment_errors(a, j, &mut errors);
        track.segment_errors(j, b, &mut errors);
    }
    (0..n).filter(|&j| is_wp[j]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::quat_from_rotvec;

    /// A demonstration whose observed poses equal its commands.
    struct Demo {
        actions: Vec<Action>,
        pos: Vec<[f32; 3]>,
        quat: Vec<[f32; 4]>,
    }

    impl Demo {
        fn new(pos: &[[f64; 3]], yaw: &[f64], grip: &[f32]) -> Self {
            let q: Vec<[f32; 4]> = yaw
                .iter()
                .map(|&y| quat_from_rotvec([0.0, 0.0, y]).map(|v| v as f32))
                .collect();
            let p: Vec<[f32; 3]> = pos.iter().map(|p| p.map(|v| v as f32)).collect();
            let actions = (0..pos.len())
                .map(|t| Action::new(p[t], q[t], grip[t]))
                .collect();
            Demo {
                actions,
                pos: p,
                quat: q,
            }
        }

        fn select(&self, eps: f64, method: AweSelection) -> Vec<usize> {
            extract_waypoints(
                &self.actions,
                &self.pos,
                &self.quat,
                &AweConfig { eps, method },
            )
            .unwrap()
        }

        fn outcome(&self, eps: f64, method: AweSelection) -> AweOutcome {
            extract_waypoints_detailed(
                None,
                &self.actions,
                &self.pos,
                &self.quat,
                &AweConfig { eps, method },
            )
            .unwrap()
        }

        fn error(&self, w: &[usize]) -> f64 {
            waypoint_error(&self.actions, &self.pos, &self.quat, w).unwrap()
        }
    }

    /// Deterministic noise in [-1, 1].
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        }
    }

    /// Constant-speed samples along straight legs through `corners` (`steps[i]` samples on
    /// leg i), ending exactly at the last corner. Returns the path and the corner frames.
    fn polyline(corners: &[[f64; 3]], steps: &[usize]) -> (Vec<[f64; 3]>, Vec<usize>) {
        let mut path = vec![corners[0]];
        let mut at = Vec::new();
        for (leg, &k) in steps.iter().enumerate() {
            let (s, e) = (corners[leg], corners[leg + 1]);
            for i in 1..=k {
                let u = i as f64 / k as f64;
                path.push([0, 1, 2].map(|d| s[d] + u * (e[d] - s[d])));
            }
            at.push(path.len() - 1);
        }
        (path, at)
    }

    const EPS_SMALL: [f64; 4] = [1e-4, 1e-3, 5e-3, 1e-2];

    #[test]
    fn piecewise_linear_path_gives_its_corners() {
        // Legs of 0.16, 0.24 and 0.20 m at 2 cm per step with right-angle turns: moving a
        // waypoint one frame off a corner leaves the corner ~2 cm off the chord, far above
        // every eps tried, while on-leg frames are collinear (error ~1e-9 from f32).
        let corners = [
            [0.0, 0.0, 0.0],
            [0.16, 0.0, 0.0],
            [0.16, 0.24, 0.0],
            [0.16, 0.24, 0.2],
        ];
        let (path, at) = polyline(&corners, &[8, 12, 10]);
        let n = path.len();
        assert_eq!(at, vec![8, 20, 30]);
        let demo = Demo::new(&path, &vec![0.3; n], &vec![0.0; n]);
        for eps in EPS_SMALL {
            assert_eq!(demo.select(eps, AweSelection::Dp), at, "dp eps {eps}");
            assert_eq!(
                demo.select(eps, AweSelection::Greedy),
                at,
                "greedy eps {eps}"
            );
        }
        // With a gripper close at frame 14 (mid leg 2), the frame before it joins the set.
        let mut grip = vec![0.0; n];
        grip[14..].iter_mut().for_each(|g| *g = 1.0);
        let demo = Demo::new(&path, &vec![0.3; n], &grip);
        for eps in EPS_SMALL {
            assert_eq!(demo.select(eps, AweSelection::Dp), vec![8, 13, 20, 30]);
            // Greedy also keeps the first frame with the new command (the authors' seed).
            assert_eq!(
                demo.select(eps, AweSelection::Greedy),
                vec![8, 13, 14, 20, 30]
            );
        }
    }

    #[test]
    fn straight_line_gives_only_the_forced_frames() {
        let n = 40;
        let path: Vec<[f64; 3]> = (0..n)
            .map(|t| [0.01 * t as f64, 0.005 * t as f64, 0.3 - 0.002 * t as f64])
            .collect();
        let demo = Demo::new(&path, &vec![0.0; n], &vec![1.0; n]);
        for eps in EPS_SMALL.into_iter().chain([0.1, 1.0]) {
            assert_eq!(demo.select(eps, AweSelection::Dp), vec![n - 1]);
            assert_eq!(demo.select(eps, AweSelection::Greedy), vec![n - 1]);
        }
        let mut grip = vec![0.0; n];
        grip[25..].iter_mut().for_each(|g| *g = 1.0);
        let demo = Demo::new(&path, &vec![0.0; n], &grip);
        assert_eq!(forced_waypoints(&demo.actions), vec![24, n - 1]);
        for eps in EPS_SMALL {
            assert_eq!(demo.select(eps, AweSelection::Dp), vec![24, n - 1]);
        }
        // A gripper change right after frame 0 forces frame 0 itself.
        let mut grip = vec![1.0; n];
        grip[0] = 0.0;
        let demo = Demo::new(&path, &vec![0.0; n], &grip);
        assert_eq!(demo.select(1e-3, AweSelection::Dp), vec![0, n - 1]);
    }

    #[test]
    fn rotation_only_path_gives_the_rotation_corners() {
        // Position fixed; yaw at +0.04 rad/step for 10 steps, -0.03 for 12, +0.05 for 8.
        // Skipping a corner by one frame errs by >= 0.03 rad at the corner; slerp within a
        // leg reproduces the constant-rate yaw exactly (up to ~1e-6 from its nlerp branch).
        let rates = [(0.04, 10), (-0.03, 12), (0.05, 8)];
        let mut yaw = vec![0.1];
        let mut at = Vec::new();
        for (r, k) in rates {
            for _ in 0..k {
                yaw.push(yaw.last().unwrap() + r);
            }
            at.push(yaw.len() - 1);
        }
        let n = yaw.len();
        let demo = Demo::new(&vec![[0.1, -0.2, 0.3]; n], &yaw, &vec![0.0; n]);
        for eps in EPS_SMALL {
            assert_eq!(demo.select(eps, AweSelection::Dp), at, "dp eps {eps}");
            assert_eq!(
                demo.select(eps, AweSelection::Greedy),
                at,
                "greedy eps {eps}"
            );
        }
    }

    #[test]
    fn hand_worked_six_frames() {
        // Commanded (cm): 0:(0,0) 1:(1,0) 2:(2,0) 3:(3,0) 4:(3,1) 5:(3,2), z = 0, constant
        // orientation (rotation error 0). Observed = commanded except frame 1 at (1, 0.2):
        // a 2 mm bump. Distances to chords (cm), |cross| / |chord|:
        // - {5}, chord (0,0)->(3,2), |d| = sqrt(13): frame 1 |1*2 - 0.2*3| / 3.606 = 0.388,
        //   frame 2 4 / 3.606 = 1.109, frame 3 6 / 3.606 = 1.664, frame 4 3 / 3.606 = 0.832.
        //   Error 6 / sqrt(13) cm = 0.016641 m.
        // - {3, 5}: chord 0->3 on the x axis, frame 1 is 0.2 cm off; chord 3->5 holds frames
        //   3 and 4 exactly. Error 0.002 m.
        // - {2, 5}: 0->2 gives frame 1 0.2 cm; chord (2,0)->(3,2), |d| = sqrt(5): frame 3
        //   |1*2 - 0*1| / 2.236 = 0.894 cm, frame 4 |1*2 - 1*1| / 2.236 = 0.447 cm.
        //   Error 2 / sqrt(5) cm = 0.0089443 m.
        // - {4, 5}: chord (0,0)->(3,1) leaves frame 3 at 3 / sqrt(10) = 0.949 cm; {1, 5}:
        //   chord (1,0)->(3,2) leaves frame 3 at 2 / sqrt(2) = 1.414 cm.
        // - every frame: frame 1 against 1->2 is still 0.2 cm off, so 0.002 m.
        // Hence eps 0.02 -> {5}; eps 0.01 -> two waypoints, {2,5} and {4,5} both pass (0.00894,
        // 0.00949) and the earliest predecessor of 5 wins: {2, 5}; eps 0.003 -> only {3, 5};
        // eps 0.001 -> not even every frame meets it: all frames 1..=5.
        let cm = |x: f64, y: f64| [x / 100.0, y / 100.0, 0.0];
        let cmd = [
            cm(0.0, 0.0),
            cm(1.0, 0.0),
            cm(2.0, 0.0),
            cm(3.0, 0.0),
            cm(3.0, 1.0),
            cm(3.0, 2.0),
        ];
        let mut demo = Demo::new(&cmd, &[0.0; 6], &[0.0; 6]);
        demo.pos[1] = [0.01, 0.002, 0.0];
        let close = |a: f64, b: f64| (a - b).abs() < 1e-6;
        assert!(close(demo.error(&[5]), 0.06 / 13f64.sqrt()));
        assert!(close(demo.error(&[3, 5]), 0.002));
        assert!(close(demo.error(&[2, 5]), 0.02 / 5f64.sqrt()));
        assert!(close(demo.error(&[4, 5]), 0.03 / 10f64.sqrt()));
        assert!(close(demo.error(&[1, 5]), 0.02 / 2f64.sqrt()));
        assert!(close(demo.error(&[1, 2, 3, 4, 5]), 0.002));
        let fe = waypoint_frame_errors(&demo.actions, &demo.pos, &demo.quat, &[3, 5]).unwrap();
        for (got, want) in fe.iter().zip([0.0, 0.002, 0.0, 0.0, 0.0, 0.0]) {
            assert!(close(*got, want), "{fe:?}");
        }
        assert_eq!(demo.select(0.02, AweSelection::Dp), vec![5]);
        assert_eq!(demo.select(0.01, AweSelection::Dp), vec![2, 5]);
        assert_eq!(demo.select(0.003, AweSelection::Dp), vec![3, 5]);
        let o = demo.outcome(0.001, AweSelection::Dp);
        assert_eq!(o.waypoints, vec![1, 2, 3, 4, 5]);
        assert!(!o.budget_met && close(o.error, 0.002));
        // Greedy at 0.003: {5} is worst at frame 3 (1.664 cm); {3, 5} then meets it.
        assert_eq!(demo.select(0.003, AweSelection::Greedy), vec![3, 5]);
        let o = demo.outcome(0.003, AweSelection::Dp);
        assert!(o.budget_met && close(o.error, 0.002));
    }

    /// A curved 3-D path with yaw motion, a gripper close, and observations that lag the
    /// commands and carry noise.
    fn noisy_curve(n: usize, seed: u64) -> Demo {
        let mut rng = Lcg(seed);
        let cmd: Vec<[f64; 3]> = (0..n)
            .map(|t| {
                let s = t as f64 / n as f64;
                [
                    0.2 * (3.0 * s).cos(),
                    0.15 * (5.0 * s).sin(),
                    0.1 + 0.05 * s,
                ]
            })
            .collect();
        let yaw: Vec<f64> = (0..n)
            .map(|t| 0.8 * (4.0 * t as f64 / n as f64).sin())
            .collect();
        let grip: Vec<f32> = (0..n).map(|t| if t >= n / 2 { 1.0 } else { 0.0 }).collect();
        let mut demo = Demo::new(&cmd, &yaw, &grip);
        for t in 0..n {
            // Observed: a tenth of a step behind the command (tracking lag) plus 0.3 mm
            // noise.
            let prev = cmd[t.saturating_sub(1)];
            for d in 0..3 {
                demo.pos[t][d] = (0.9 * cmd[t][d] + 0.1 * prev[d] + 3e-4 * rng.next()) as f32;
            }
            let q = quat_from_rotvec([0.002 * rng.next(), 0.002 * rng.next(), yaw[t]]);
            demo.quat[t] = q.map(|v| v as f32);
        }
        demo
    }

    #[test]
    fn count_is_non_increasing_in_eps_and_budget_is_met() {
        let demo = noisy_curve(150, 7);
        let mut prev = usize::MAX;
        for eps in [1e-4, 1e-3, 2e-3, 5e-3, 1e-2, 2e-2, 5e-2, 0.2, 1.0] {
            let o = demo.outcome(eps, AweSelection::Dp);
            assert!(
                o.waypoints.len() <= prev,
                "eps {eps}: {} > {prev}",
                o.waypoints.len()
            );
            prev = o.waypoints.len();
            assert_eq!(o.error, demo.error(&o.waypoints));
            // The lag and noise stay below 5 mm + 5 mrad, so from there on a budget exists.
            assert!(eps < 5e-3 || o.budget_met, "eps {eps}");
            if o.budget_met {
                assert!(o.error < eps);
                let g = demo.outcome(eps, AweSelection::Greedy);
                assert!(
                    g.budget_met && g.error < eps,
                    "greedy eps {eps}: {}",
                    g.error
                );
                assert!(o.waypoints.len() <= g.waypoints.len(), "eps {eps}");
            } else {
                // Only when not even every frame meets it: then every frame is returned.
                assert_eq!(o.waypoints, (1..150).collect::<Vec<_>>());
            }
        }
        // The smallest budget is below the lag, the largest leaves only the forced frames.
        assert!(!demo.outcome(1e-4, AweSelection::Dp).budget_met);
        assert_eq!(demo.select(1.0, AweSelection::Dp), vec![74, 149]);
    }

    #[test]
    fn dp_is_optimal_on_small_cases() {
        // Brute force over every superset of the forced frames on short noisy curves.
        let mut checked = 0;
        for seed in 0..6 {
            let demo = noisy_curve(11, seed);
            let n = 11;
            let forced = forced_waypoints(&demo.actions);
            for eps in [5e-3, 1e-2, 2e-2, 5e-2, 0.1, 0.3] {
                let o = demo.outcome(eps, AweSelection::Dp);
                if !o.budget_met {
                    continue;
                }
                checked += 1;
                let mut best = usize::MAX;
                for mask in 0u32..(1 << (n - 1)) {
                    let w: Vec<usize> = (0..n)
                        .filter(|&j| forced.contains(&j) || (j >= 1 && mask & (1 << (j - 1)) != 0))
                        .collect();
                    if w.len() < best && demo.error(&w) < eps {
                        best = w.len();
                    }
                }
                assert_eq!(o.waypoints.len(), best, "seed {seed} eps {eps}: {o:?}");
                for f in &forced {
                    assert!(o.waypoints.contains(f));
                }
            }
        }
        assert!(checked >= 18, "only {checked} cases met their budget");
    }

    #[test]
    fn gripper_toggles_are_always_waypoints() {
        let mut demo = noisy_curve(120, 3);
        // Open again at 90, close at 100 (plus the close at 60 from `noisy_curve`).
        for t in 90..100 {
            demo.actions[t].0[7] = 0.0;
        }
        let forced = forced_waypoints(&demo.actions);
        assert_eq!(forced, vec![59, 89, 99, 119]);
        for eps in [1e-3, 5e-3, 2e-2, 0.1, 10.0] {
            for method in [AweSelection::Dp, AweSelection::Greedy] {
                let w = demo.select(eps, method);
                for f in &forced {
                    assert!(w.contains(f), "{method:?} eps {eps}: {f} not in {w:?}");
                }
                if method == AweSelection::Greedy {
                    for f in [60, 90, 100] {
                        assert!(w.contains(&f), "greedy eps {eps}: {f} not in {w:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn relabelling_points_strictly_after() {
        // Waypoints 3, 7, 9 of 10 frames shift to 4, 8, 9.
        assert_eq!(shift_waypoints(&[3, 7, 9], 10), vec![4, 8, 9]);
        assert_eq!(
            waypoint_label_indices(&[3, 7, 9], 10).unwrap(),
            vec![4, 4, 4, 4, 8, 8, 8, 8, 9, 9]
        );
        // A waypoint just before the last clamps onto it.
        assert_eq!(shift_waypoints(&[8, 9], 10), vec![9]);
        assert_eq!(waypoint_label_indices(&[8, 9], 10).unwrap(), vec![9; 10]);
        // Steps at and after the last waypoint keep their own action.
        assert_eq!(
            waypoint_label_indices(&[2, 5], 8).unwrap(),
            vec![3, 3, 3, 5, 5, 5, 6, 7]
        );
        let demo = Demo::new(
            &(0..6).map(|t| [t as f64, 0.0, 0.0]).collect::<Vec<_>>(),
            &[0.0; 6],
            &[0.0; 6],
        );
        let r = relabel_to_waypoints(&demo.actions, &[1, 5]).unwrap();
        let xs: Vec<f32> = r.iter().map(|a| a.pos()[0]).collect();
        assert_eq!(xs, vec![2.0, 2.0, 5.0, 5.0, 5.0, 5.0]);
        assert!(waypoint_label_indices(&[3, 3], 10).is_err());
        assert!(waypoint_label_indices(&[10], 10).is_err());
        assert!(waypoint_label_indices(&[], 10).is_err());
    }

    #[test]
    fn summary_counts_and_ratio() {
        let mut s = AweSummary::of_demo(&[7, 15, 23, 31], 32);
        assert_eq!(s.frames_per_waypoint(), 8.0);
        assert_eq!(s.waypoints_per_frame(), 0.125);
        s.add(&[9, 19], 20);
        assert_eq!((s.demos, s.frames, s.waypoints), (2, 52, 6));
        assert_eq!(
            s.to_string(),
            "6 waypoints / 52 frames over 2 demos (1:8.7)"
        );
        assert_eq!(AweSummary::default().waypoints_per_frame(), 0.0);
    }

    #[test]
    fn config_serde_and_defaults() {
        let d = AweConfig::default();
        assert_eq!((d.eps, d.method), (0.005, AweSelection::Dp));
        let c: AweConfig = serde_json::from_str(r#"{"eps": 0.01, "method": "greedy"}"#).unwrap();
        assert_eq!((c.eps, c.method), (0.01, AweSelection::Greedy));
        let c: AweConfig = serde_json::from_str(r#"{"method": "dp"}"#).unwrap();
        assert_eq!(c.eps, 0.005);
        assert!(serde_json::from_str::<AweConfig>(r#"{"eps": 0.01, "bogus": 1}"#).is_err());
        assert!(serde_json::from_str::<AweConfig>(r#"{"method": "Dp"}"#).is_err());
        assert_eq!(
            serde_json::to_string(&d).unwrap(),
            r#"{"eps":0.005,"method":"dp"}"#
        );
    }

    #[test]
    fn errors_name_the_problem() {
        let demo = noisy_curve(10, 1);
        let run = |demo_ix: usize, d: &Demo, eps: f64| {
            extract_waypoints_for_demo(
                demo_ix,
                &d.actions,
                &d.pos,
                &d.quat,
                &AweConfig {
                    eps,
                    method: AweSelection::Dp,
                },
            )
            .unwrap_err()
            .to_string()
        };
        for (eps, shown) in [
            (0.0, "0"),
            (-1.0, "-1"),
            (f64::NAN, "NaN"),
            (f64::INFINITY, "inf"),
        ] {
            let e = run(4, &demo, eps);
            assert!(
                e.contains("eps") && e.contains(shown) && e.contains("> 0") && e.contains("demo 4"),
                "{e}"
            );
        }
        let e = AweConfig {
            eps: -1.0,
            method: AweSelection::Greedy,
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("-1") && e.contains("finite value > 0"), "{e}");

        let one = Demo::new(&[[0.0; 3]], &[0.0], &[0.0]);
        let e = run(2, &one, 0.005);
        assert!(
            e.contains("demo 2") && e.contains("at least 2 frames, got 1"),
            "{e}"
        );

        let mut short = noisy_curve(10, 1);
        short.pos.pop();
        let e = run(5, &short, 0.005);
        assert!(e.contains("10 actions, 9 eef_pos, 10 eef_quat"), "{e}");

        let mut bad = noisy_curve(10, 1);
        bad.pos[3][1] = f32::NAN;
        let e = run(6, &bad, 0.005);
        assert!(
            e.contains("demo 6") && e.contains("eef_pos at frame 3 component 1 is NaN"),
            "{e}"
        );
        let mut bad = noisy_curve(10, 1);
        bad.quat[2] = [0.0; 4];
        let e = run(6, &bad, 0.005);
        assert!(e.contains("eef_quat at frame 2"), "{e}");
        let mut bad = noisy_curve(10, 1);
        bad.actions[8].0[7] = f32::INFINITY;
        let e = run(6, &bad, 0.005);
        assert!(e.contains("action at frame 8 component 7 is inf"), "{e}");

        // Waypoint sets handed to the error must be sorted, in range and end at T - 1.
        let err = |w: &[usize]| waypoint_error(&demo.actions, &demo.pos, &demo.quat, w);
        assert!(err(&[5]).unwrap_err().to_string().contains("last frame 9"));
        assert!(err(&[5, 4, 9]).is_err());
        assert!(err(&[12]).unwrap_err().to_string().contains("0..=9"));
    }

    /// Timing of one T = 500 selection; run with
    /// `cargo test --release -p segbench-core awe_timing -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn awe_timing_t500() {
        let demo = noisy_curve(500, 11);
        for eps in [1e-3, 5e-3, 1e-2, 5e-2] {
            for method in [AweSelection::Dp, AweSelection::Greedy] {
                let t0 = std::time::Instant::now();
                let o = demo.outcome(eps, method);
                let dt = t0.elapsed();
                println!(
                    "T=500 eps {eps} {method:?}: {} waypoints, error {:.5}, met {}, {:.1} ms",
                    o.waypoints.len(),
                    o.error,
                    o.budget_met,
                    dt.as_secs_f64() * 1e3
                );
            }
        }
    }
}
