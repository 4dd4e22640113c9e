//! Shared scripted-expert machinery: a waypoint planner that moves the end effector between
//! keyposes with smooth minimum-jerk profiles, seeded duration variation, slerped rotation and
//! dwells, so SegDiff's keypose extraction (gripper toggles, ends of stopped runs) finds exactly
//! the keyposes the expert planned.
//!
//! Rules the planner enforces: every [`Move`] ends at its target with a dwell of at least
//! [`MotionConfig::dwell`]`[0]` (>= 2) control steps in which the commanded pose is repeated
//! bit-for-bit (the palm lands exactly on it, so velocity is exactly zero); gripper commands
//! change only during a dwell ([`PlanStep::Grip`]), and the expert then waits until the fingers
//! stop moving before the next motion. Intermediate shape (coming down from above, lifting
//! before travelling) is given by a curved [`Path`], never by stopping, so a waypoint is always a
//! keypose. [`WaypointExpert::replan`] replaces the remaining plan (the banana task's re-plan).

use std::collections::VecDeque;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use segbench_core::{Action, EnvError, Expert, Observation};

use crate::sim::{GripperConfig, Quat, Vec3};
use crate::task::ExpertContext;

/// A target end-effector pose plus gripper command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeyPose {
    /// TCP position (m).
    pub pos: Vec3,
    /// TCP orientation.
    pub quat: Quat,
    /// Gripper command, 0 = open .. 1 = closed.
    pub gripper: f32,
}

impl KeyPose {
    /// Builds a keypose.
    pub fn new(pos: Vec3, quat: Quat, gripper: f32) -> Self {
        KeyPose { pos, quat, gripper }
    }

    /// As an 8-d action.
    pub fn to_action(&self) -> Action {
        Action::new(self.pos.to_array(), self.quat.to_array(), self.gripper)
    }
}

/// The geometric path of a move (timing is always minimum-jerk).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Path {
    /// A straight line.
    Straight,
    /// A cubic Bezier curve: the first control point is `start + depart`, the second
    /// `target + approach`. `approach = (0, 0, h)` arrives vertically from above; `depart =
    /// (0, 0, h)` leaves vertically upward.
    Curve {
        /// Offset of the first control point from the start.
        depart: Vec3,
        /// Offset of the second control point from the target.
        approach: Vec3,
    },
    /// A circular arc about the line through `center` along `axis` (any length), from the start
    /// to the target: the angle about the axis, the radius and the axial offset are all
    /// interpolated, so the start and target need not be at the same radius. Use it to orbit
    /// the palm around a hinge (tap handle, door) while the rotation is slerped.
    Arc {
        /// A point on the rotation axis.
        center: Vec3,
        /// Axis direction (normalised internally; turning is right-handed about it).
        axis: Vec3,
    },
}

impl Path {
    /// Arrive vertically from `h` above the target.
    pub fn from_above(h: f32) -> Path {
        Path::Curve {
            depart: Vec3::ZERO,
            approach: Vec3::new(0.0, 0.0, h),
        }
    }

    /// Leave vertically up by `up`, arrive vertically from `down` above the target.
    pub fn up_over_down(up: f32, down: f32) -> Path {
        Path::Curve {
            depart: Vec3::new(0.0, 0.0, up),
            approach: Vec3::new(0.0, 0.0, down),
        }
    }
}

/// One motion to a keypose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Move {
    /// Target TCP position.
    pub pos: Vec3,
    /// Target TCP orientation.
    pub quat: Quat,
    /// Path shape.
    pub path: Path,
    /// Nominal speed along the path in m/s (`None`: [`MotionConfig::speed`]).
    pub speed: Option<f32>,
    /// Fraction of the move's duration in which the rotation completes (0 < r <= 1; default
    /// 1). A smaller share aligns the fingers before a final approach.
    pub rot_share: f32,
}

impl Move {
    /// A straight move to `pos`, `quat`.
    pub fn to(pos: Vec3, quat: Quat) -> Move {
        Move {
            pos,
            quat,
            path: Path::Straight,
            speed: None,
            rot_share: 1.0,
        }
    }

    /// Same move with another path.
    pub fn path(mut self, path: Path) -> Move {
        self.path = path;
        self
    }

    /// Same move with a nominal speed (m/s).
    pub fn speed(mut self, speed: f32) -> Move {
        self.speed = Some(speed);
        self
    }

    /// Same move with the rotation done within the first `share` of the duration.
    pub fn rot_share(mut self, share: f32) -> Move {
        self.rot_share = share;
        self
    }
}

/// One item of a plan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PlanStep {
    /// Move to a keypose, then dwell.
    Move(Move),
    /// Change the gripper command in place and wait for the fingers to settle.
    Grip(f32),
    /// Hold the current pose for this many extra control steps.
    Dwell(usize),
}

/// Timing parameters of the planner.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionConfig {
    /// Control period in s (default 0.05).
    pub control_dt: f32,
    /// Nominal path speed in m/s (default 0.15).
    pub speed: f32,
    /// Nominal rotation speed in rad/s (default 1.0).
    pub ang_speed: f32,
    /// Shortest move in control steps (default 8).
    pub min_steps: usize,
    /// Relative duration variation: durations are scaled by U(1 - j, 1 + j) (default 0.3).
    pub jitter: f32,
    /// Inclusive range of dwell lengths after each move, in control steps (default [2, 3]).
    pub dwell: [usize; 2],
    /// Peak linear speed the profile may reach (m/s; default 80% of the gripper limit).
    pub peak_lin_speed: f32,
    /// Peak angular speed the profile may reach (rad/s; default 80% of the gripper limit).
    pub peak_ang_speed: f32,
    /// Finger closure change per step below which the fingers count as settled (default 0.002).
    pub grip_settle_tol: f32,
    /// Consecutive settled steps needed (default 2).
    pub grip_settle_steps: usize,
    /// Minimum steps to wait after a gripper change (default 3).
    pub grip_min_steps: usize,
    /// Maximum steps to wait after a gripper change (default 30).
    pub grip_max_steps: usize,
}

impl Default for MotionConfig {
    fn default() -> Self {
        MotionConfig::for_gripper(&GripperConfig::default())
    }
}

impl MotionConfig {
    /// Defaults with peak speeds at 80% of `g`'s limits.
    pub fn for_gripper(g: &GripperConfig) -> Self {
        MotionConfig {
            control_dt: 0.05,
            speed: 0.15,
            ang_speed: 1.0,
            min_steps: 8,
            jitter: 0.3,
            dwell: [2, 3],
            peak_lin_speed: 0.8 * g.max_lin_speed,
            peak_ang_speed: 0.8 * g.max_ang_speed,
            grip_settle_tol: 0.002,
            grip_settle_steps: 2,
            grip_min_steps: 3,
            grip_max_steps: 30,
        }
    }
}

/// Minimum-jerk time scaling: 10t^3 - 15t^4 + 6t^5 on [0, 1].
/// The time-scaling every expert move uses: a quadratic ease-out, `s = 1 - (1 - t)^2`.
///
/// Why not minimum jerk: a min-jerk move starts from zero velocity, so the first actions of
/// every segment sit within a fraction of a millimetre of the current pose. A policy that
/// sees only the current state (SegDiff with h = 1, like the paper's RLBench setting)
/// cannot tell "about to start" from "at rest" and stalls at every segment start. The
/// ease-out moves off at its peak speed (2x the mean, inside the gripper's velocity limit)
/// and decelerates linearly to rest at the keypose, so the commanded lead is a function of
/// the remaining distance (Markov-consistent) and arrivals are still smooth stops that the
/// keypose extractor finds.
pub fn ease_out(t: f32) -> f32 {
    let t = t.clamp(0.0, 1.0);
    1.0 - (1.0 - t) * (1.0 - t)
}

/// Peak speed of [`ease_out`] relative to the mean speed.
pub const EASE_OUT_PEAK: f32 = 2.0;

/// Minimum-jerk time scaling `10 t^3 - 15 t^4 + 6 t^5` (kept for comparison and tests).
pub fn min_jerk(t: f32) -> f32 {
    let t = t.clamp(0.0, 1.0);
    t * t * t * (10.0 + t * (-15.0 + 6.0 * t))
}

/// The yaw (rotation about +z) of `q`'s x axis.
pub fn yaw_of(q: Quat) -> f32 {
    let x = q * Vec3::X;
    x.y.atan2(x.x)
}

/// Among `yaw + k * period` picks the angle closest to `reference` (use period pi/2 for a
/// square object, pi for a rectangular one), so the gripper turns as little as possible.
pub fn nearest_yaw(yaw: f32, period: f32, reference: f32) -> f32 {
    let k = ((reference - yaw) / period).round();
    yaw + k * period
}

/// A generator for an expert's own choices (e.g. which of two approach modes to demonstrate),
/// derived from the episode seed and a task-specific salt so it is independent of the scene
/// draws and of the planner's timing draws.
pub fn expert_rng(seed: u64, salt: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0xD1B5_4A32_D192_ED03) ^ salt)
}

/// Top-down grasp orientation (fingers down) turned by `yaw` about +z.
pub fn top_down(yaw: f32) -> Quat {
    Quat::from_rotation_z(yaw)
}

#[derive(Debug, Clone, Copy)]
enum Curve {
    Bezier([Vec3; 4]),
    Arc {
        center: Vec3,
        axis: Vec3,
        a0: f32,
        a1: f32,
        v0: Vec3,
        theta: f32,
        scale1: f32,
        end: Vec3,
    },
}

impl Curve {
    fn new(p0: Vec3, p1: Vec3, path: Path) -> Curve {
        match path {
            Path::Straight => {
                Curve::Bezier([p0, p0 + (p1 - p0) / 3.0, p0 + (p1 - p0) * (2.0 / 3.0), p1])
            }
            Path::Curve { depart, approach } => Curve::Bezier([p0, p0 + depart, p1 + approach, p1]),
            Path::Arc { center, axis } => {
                let n = axis.normalize_or_zero();
                let (r0, r1) = (p0 - center, p1 - center);
                let (a0, a1) = (r0.dot(n), r1.dot(n));
                let (v0, v1) = (r0 - n * a0, r1 - n * a1);
                if n == Vec3::ZERO || v0.length() < 1e-6 || v1.length() < 1e-6 {
                    // Degenerate arc (on the axis): fall back to a straight line.
                    return Curve::new(p0, p1, Path::Straight);
                }
                let theta = n.dot(v0.cross(v1)).atan2(v0.dot(v1));
                Curve::Arc {
                    center,
                    axis: n,
                    a0,
                    a1,
                    v0,
                    theta,
                    scale1: v1.length() / v0.length(),
                    end: p1,
                }
            }
        }
    }

    fn at(&self, s: f32) -> Vec3 {
        match *self {
            Curve::Bezier(ref c) => bezier(c, s),
            Curve::Arc {
                center,
                axis,
                a0,
                a1,
                v0,
                theta,
                scale1,
                end,
            } => {
                if s >= 1.0 {
                    return end;
                }
                let r = Quat::from_axis_angle(axis, s * theta) * v0;
                center + axis * (a0 + s * (a1 - a0)) + r * (1.0 + s * (scale1 - 1.0))
            }
        }
    }

    fn end(&self) -> Vec3 {
        match *self {
            Curve::Bezier(ref c) => c[3],
            Curve::Arc { end, .. } => end,
        }
    }
}

#[derive(Debug, Clone, Copy)]
enum Active {
    Idle,
    Moving {
        curve: Curve,
        q0: Quat,
        q1: Quat,
        n: usize,
        k: usize,
        rot_share: f32,
    },
    Holding {
        left: usize,
    },
    Gripping {
        waited: usize,
        stable: usize,
        last: f32,
    },
}

/// The shared waypoint expert. Tasks build a plan of [`PlanStep`]s from privileged state and
/// wrap it (or use it directly as their `Expert`).
pub struct WaypointExpert {
    cfg: MotionConfig,
    rng: ChaCha8Rng,
    gripper_index: usize,
    queue: VecDeque<PlanStep>,
    active: Active,
    current: KeyPose,
    keyposes: Vec<Action>,
    reached: usize,
    at_keypose: bool,
    steps: usize,
}

/// Salt mixed into the episode seed for the expert's own randomness, so expert timing draws are
/// independent of the scene draws.
const EXPERT_SALT: u64 = 0x9E37_79B9_7F4A_7C15;

impl WaypointExpert {
    /// An expert starting from the gripper's current command in `ctx`, with timing randomness
    /// seeded from the episode seed, executing `plan`.
    pub fn new(
        ctx: &ExpertContext<'_>,
        cfg: MotionConfig,
        plan: Vec<PlanStep>,
    ) -> Result<Self, EnvError> {
        let gripper_index = ctx.layout.field("gripper")?.start;
        let start = KeyPose::new(
            ctx.gripper.target_pos(),
            ctx.gripper.target_quat(),
            ctx.gripper.command(),
        );
        Ok(Self::from_parts(start, gripper_index, cfg, ctx.seed, plan))
    }

    /// An expert from explicit parts: the start command, the index of `gripper` in the
    /// observation vector, timing config, seed and plan.
    pub fn from_parts(
        start: KeyPose,
        gripper_index: usize,
        cfg: MotionConfig,
        seed: u64,
        plan: Vec<PlanStep>,
    ) -> Self {
        let mut e = WaypointExpert {
            cfg,
            rng: ChaCha8Rng::seed_from_u64(seed ^ EXPERT_SALT),
            gripper_index,
            queue: VecDeque::new(),
            active: Active::Idle,
            current: start,
            keyposes: Vec::new(),
            reached: 0,
            at_keypose: false,
            steps: 0,
        };
        e.push_plan(plan);
        e
    }

    fn push_plan(&mut self, plan: Vec<PlanStep>) {
        let mut gripper = self.current.gripper;
        // Whether the last keypose in the list is where the commanded pose will be when this
        // plan starts (then a leading Grip modifies it instead of adding one).
        let mut last_is_current = self.at_keypose && !self.keyposes.is_empty();
        for step in &plan {
            match *step {
                PlanStep::Move(m) => {
                    self.keyposes
                        .push(KeyPose::new(m.pos, m.quat, gripper).to_action());
                    last_is_current = true;
                }
                PlanStep::Grip(g) => {
                    gripper = g.clamp(0.0, 1.0);
                    if last_is_current {
                        if let Some(k) = self.keyposes.last_mut() {
                            k.0[7] = gripper;
                        }
                    } else {
                        // A toggle at the start pose is a keypose of its own.
                        let mut k = self.current;
                        k.gripper = gripper;
                        self.keyposes.push(k.to_action());
                        last_is_current = true;
                    }
                }
                PlanStep::Dwell(_) => {}
            }
        }
        self.queue.extend(plan);
    }

    /// Replaces everything not yet executed (including a move in progress, which stops where
    /// it is) with `plan`, starting from the last commanded pose. Keyposes already reached stay
    /// in [`Expert::planned_keyposes`].
    pub fn replan(&mut self, plan: Vec<PlanStep>) {
        self.queue.clear();
        if matches!(self.active, Active::Moving { .. }) {
            self.at_keypose = false;
        }
        self.active = Active::Idle;
        self.keyposes.truncate(self.reached);
        if let Some(k) = self.keyposes.last_mut().filter(|_| self.at_keypose) {
            k.0[7] = self.current.gripper;
        }
        self.push_plan(plan);
    }

    /// Boxes the expert for `Task::expert`.
    pub fn boxed(self) -> Box<dyn Expert> {
        Box::new(self)
    }

    /// What most tasks' `Task::expert` returns: `plan` executed from the gripper's current
    /// command with the gripper's own motion limits, boxed (`None` when the observation
    /// layout has no `gripper` field).
    pub fn for_plan(ctx: &ExpertContext<'_>, plan: Vec<PlanStep>) -> Option<Box<dyn Expert>> {
        let cfg = MotionConfig::for_gripper(ctx.gripper.config());
        WaypointExpert::new(ctx, cfg, plan)
            .ok()
            .map(WaypointExpert::boxed)
    }

    /// The last commanded keypose (pose + gripper).
    pub fn current(&self) -> KeyPose {
        self.current
    }

    /// Whether the whole plan has been executed (the expert now holds its last pose).
    pub fn is_finished(&self) -> bool {
        matches!(self.active, Active::Idle) && self.queue.is_empty()
    }

    /// Whether a move is in progress.
    pub fn is_moving(&self) -> bool {
        matches!(self.active, Active::Moving { .. })
    }

    /// Control steps acted so far.
    pub fn steps(&self) -> usize {
        self.steps
    }

    fn start_move(&mut self, m: Move) {
        let p0 = self.current.pos;
        let q0 = self.current.quat;
        let q1 = if q0.dot(m.quat) < 0.0 {
            -m.quat
        } else {
            m.quat
        };
        let curve = Curve::new(p0, m.pos, m.path);
        // Path length and the largest |dp/ds| by sampling the curve.
        let (mut len, mut max_deriv) = (0.0f32, 0.0f32);
        let mut prev = p0;
        const N: usize = 64;
        for i in 1..=N {
            let p = curve.at(i as f32 / N as f32);
            let step = (p - prev).length();
            len += step;
            max_deriv = max_deriv.max(step * N as f32);
            prev = p;
        }
        let angle = q0.angle_between(q1);
        let rot_share = if m.rot_share.is_finite() {
            m.rot_share.clamp(0.05, 1.0)
        } else {
            1.0
        };
        let speed = m.speed.unwrap_or(self.cfg.speed).max(1e-3);
        let dt = self.cfg.control_dt;
        let nominal = (len / speed)
            .max(angle / (self.cfg.ang_speed.max(1e-3) * rot_share))
            .max(self.cfg.min_steps as f32 * dt);
        let j = self.cfg.jitter.clamp(0.0, 0.9);
        let factor = if j > 0.0 {
            self.rng.random_range(1.0 - j..=1.0 + j)
        } else {
            1.0
        };
        // The profile's peak speed is EASE_OUT_PEAK x its mean speed.
        let feasible = (EASE_OUT_PEAK * max_deriv / self.cfg.peak_lin_speed.max(1e-3))
            .max(EASE_OUT_PEAK * angle / (self.cfg.peak_ang_speed.max(1e-3) * rot_share));
        let duration = (nominal * factor).max(feasible);
        let n = ((duration / dt).ceil() as usize).max(1);
        self.active = Active::Moving {
            curve,
            q0,
            q1,
            n,
            k: 0,
            rot_share,
        };
        self.at_keypose = false;
    }

    fn draw_dwell(&mut self) -> usize {
        let [lo, hi] = self.cfg.dwell;
        let lo = lo.max(2);
        let hi = hi.max(lo);
        self.rng.random_range(lo..=hi)
    }

    fn next_action(&mut self, obs: &Observation) -> Result<Action, EnvError> {
        let opening = *obs
            .state
            .get(self.gripper_index)
            .ok_or_else(|| EnvError::Backend {
                task: "expert".into(),
                message: format!(
                    "observation has {} values, gripper index is {}",
                    obs.state.len(),
                    self.gripper_index
                ),
            })?;
        // Each loop iteration either returns an action or finishes a phase.
        loop {
            match self.active {
                Active::Idle => match self.queue.pop_front() {
                    None => return Ok(self.current.to_action()),
                    Some(PlanStep::Move(m)) => self.start_move(m),
                    Some(PlanStep::Dwell(n)) => {
                        self.active = Active::Holding { left: n };
                    }
                    Some(PlanStep::Grip(g)) => {
                        self.current.gripper = g.clamp(0.0, 1.0);
                        self.active = Active::Gripping {
                            waited: 0,
                            stable: 0,
                            last: opening,
                        };
                        return Ok(self.current.to_action());
                    }
                },
                Active::Moving {
                    curve,
                    q0,
                    q1,
                    n,
                    k,
                    rot_share,
                } => {
                    let k = k + 1;
                    if k >= n {
                        self.current.pos = curve.end();
                        self.current.quat = q1;
                        self.reached += 1;
                        self.at_keypose = true;
                        let left = self.draw_dwell();
                        self.active = Active::Holding { left };
                    } else {
                        let t = k as f32 / n as f32;
                        self.current.pos = curve.at(ease_out(t));
                        self.current.quat = q0.slerp(q1, ease_out(t / rot_share)).normalize();
                        self.active = Active::Moving {
                            curve,
                            q0,
                            q1,
                            n,
                            k,
                            rot_share,
                        };
                    }
                    return Ok(self.current.to_action());
                }
                Active::Holding { left } => {
                    if left == 0 {
                        self.active = Active::Idle;
                        continue;
                    }
                    self.active = Active::Holding { left: left - 1 };
                    return Ok(self.current.to_action());
                }
                Active::Gripping {
                    waited,
                    stable,
                    last,
                } => {
                    let waited = waited + 1;
                    let stable = if (opening - last).abs() < self.cfg.grip_settle_tol {
                        stable + 1
                    } else {
                        0
                    };
                    let settled =
                        waited >= self.cfg.grip_min_steps && stable >= self.cfg.grip_settle_steps;
                    if settled || waited >= self.cfg.grip_max_steps {
                        self.active = Active::Idle;
                        continue;
                    }
                    self.active = Active::Gripping {
                        waited,
                        stable,
                        last: opening,
                    };
                    return Ok(self.current.to_action());
                }
            }
        }
    }
}

impl Expert for WaypointExpert {
    fn act(&mut self, obs: &Observation) -> Result<Action, EnvError> {
        let a = self.next_action(obs)?;
        self.steps += 1;
        Ok(a)
    }

    fn is_done(&self) -> bool {
        self.is_finished()
    }

    fn planned_keyposes(&self) -> Vec<Action> {
        self.keyposes.clone()
    }
}

fn bezier(c: &[Vec3; 4], s: f32) -> Vec3 {
    if s >= 1.0 {
        return c[3];
    }
    let u = 1.0 - s;
    c[0] * (u * u * u) + c[1] * (3.0 * u * u * s) + c[2] * (3.0 * u * s * s) + c[3] * (s * s * s)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs(gripper: f32) -> Observation {
        let mut s = vec![0.0; 8];
        s[7] = gripper;
        Observation::new(s)
    }

    #[test]
    fn min_jerk_endpoints() {
        assert_eq!(min_jerk(0.0), 0.0);
        assert_eq!(min_jerk(1.0), 1.0);
        assert!((min_jerk(0.5) - 0.5).abs() < 1e-6);
    }

    #[test]
    fn moves_dwell_and_keyposes() {
        let start = KeyPose::new(Vec3::new(0.0, 0.0, 0.2), Quat::IDENTITY, 0.0);
        let a = Vec3::new(0.1, 0.0, 0.05);
        let b = Vec3::new(0.1, 0.0, 0.2);
        let plan = vec![
            PlanStep::Move(Move::to(a, Quat::from_rotation_z(0.3)).path(Path::from_above(0.1))),
            PlanStep::Grip(1.0),
            PlanStep::Move(Move::to(b, Quat::from_rotation_z(0.3))),
        ];
        let mut e = WaypointExpert::from_parts(start, 7, MotionConfig::default(), 3, plan);
        let kp = e.planned_keyposes();
        assert_eq!(kp.len(), 2);
        assert_eq!(kp[0].gripper(), 1.0);
        assert_eq!(kp[0].pos(), a.to_array());
        let mut actions = Vec::new();
        for i in 0..200 {
            // Fingers "close" over a few steps after the command.
            let g = if actions.iter().any(|x: &Action| x.gripper() > 0.5) {
                (0.2 * i as f32).min(0.6)
            } else {
                0.0
            };
            actions.push(e.act(&obs(g)).unwrap());
        }
        assert!(e.is_finished());
        // The first action equal to the first keypose's pose is followed by >= 2 equal ones,
        // all before the gripper toggles.
        let first = actions
            .iter()
            .position(|x| x.pos() == a.to_array())
            .unwrap();
        let toggle = actions.iter().position(|x| x.gripper() > 0.5).unwrap();
        assert!(toggle >= first + 3, "dwell before toggle: {first} {toggle}");
        for x in &actions[first..toggle] {
            assert_eq!(x.pos(), a.to_array());
        }
        // Gripper changes only while the pose is held.
        for w in actions.windows(2) {
            if w[0].gripper() != w[1].gripper() {
                assert_eq!(w[0].pos(), w[1].pos());
                assert_eq!(w[0].quat(), w[1].quat());
            }
        }
        assert_eq!(actions.last().unwrap().pos(), b.to_array());
    }

    #[test]
    fn arc_orbits_about_axis() {
        let c = Vec3::new(0.1, 0.0, 0.1);
        let p0 = Vec3::new(0.2, 0.0, 0.1);
        let p1 = Vec3::new(0.1, 0.1, 0.1);
        let curve = Curve::new(
            p0,
            p1,
            Path::Arc {
                center: c,
                axis: Vec3::Z,
            },
        );
        for i in 0..=10 {
            let p = curve.at(i as f32 / 10.0);
            assert!(((p - c).length() - 0.1).abs() < 1e-5, "{p:?}");
        }
        let mid = curve.at(0.5);
        assert!((mid - (c + Vec3::new(0.0707107, 0.0707107, 0.0))).length() < 1e-5);
        assert_eq!(curve.at(1.0), p1);
    }

    #[test]
    fn replan_keeps_reached_keyposes() {
        let start = KeyPose::new(Vec3::new(0.0, 0.0, 0.2), Quat::IDENTITY, 0.0);
        let a = Vec3::new(0.05, 0.0, 0.2);
        let plan = vec![
            PlanStep::Move(Move::to(a, Quat::IDENTITY)),
            PlanStep::Move(Move::to(Vec3::new(0.1, 0.0, 0.2), Quat::IDENTITY)),
        ];
        let mut e = WaypointExpert::from_parts(start, 7, MotionConfig::default(), 0, plan);
        while e.planned_keyposes().len() == 2 && e.current().pos != a {
            e.act(&obs(0.0)).unwrap();
        }
        let c = Vec3::new(-0.1, 0.0, 0.2);
        e.replan(vec![PlanStep::Move(Move::to(c, Quat::IDENTITY))]);
        let kp = e.planned_keyposes();
        assert_eq!(kp.len(), 2);
        assert_eq!(kp[0].pos(), a.to_array());
        assert_eq!(kp[1].pos(), c.to_array());
        for _ in 0..100 {
            e.act(&obs(0.0)).unwrap();
        }
        assert_eq!(e.current().pos, c);
    }
}
