//! `turn_tap`: grasp the lever of a tap and turn it counter-clockwise (seen from above) by a
//! quarter turn (RLBench "turn tap"). The lever sits on a revolute joint about the vertical
//! axis of a fixed post, at a seeded position and starting angle, lightly damped so it stays
//! where it is left. The expert grasps the lever off-axis and orbits the palm about the tap
//! axis (position along the arc and yaw together, so the action quaternion changes): pinching
//! on the axis and twisting lags, then lets go. Success: turned by at least [`SUCCESS_ANGLE`]
//! and at rest. Two keyposes: the grasp (gripper closes) and the turned pose (gripper opens).

use std::f32::consts::{FRAC_PI_2, PI};

use rand_chacha::ChaCha8Rng;
use segbench_core::Expert;

use super::{default_start, uniform};
use crate::expert::{nearest_yaw, top_down, yaw_of, Move, Path, PlanStep, WaypointExpert};
use crate::sim::{
    BodyKind, Gripper, GripperStart, ImpulseJointHandle, JointSpec, Material, MotorSpec, Pose,
    Quat, RigidBodyHandle, Shape, SimError, Vec3, World,
};
use crate::task::{ExpertContext, Task};

/// Height of the post top (m); the lever sits on it.
pub const POST_HEIGHT: f32 = 0.09;
/// Post radius (m).
pub const POST_RADIUS: f32 = 0.02;
/// Half extents of the lever box (m): it reaches from the axis out to `2 * x`.
pub const LEVER_HALF: Vec3 = Vec3::new(0.065, 0.008, 0.01);
/// Distance from the axis at which the expert grasps the lever (m).
pub const GRASP_RADIUS: f32 = 0.09;
/// How far the expert turns (rad).
pub const TURN_ANGLE: f32 = FRAC_PI_2;
/// Turn needed for success (rad, 60 degrees).
pub const SUCCESS_ANGLE: f32 = PI / 3.0;
/// Angular speed below which the lever counts as at rest (rad/s).
pub const REST_ANG_SPEED: f32 = 0.05;
/// Viscous damping of the hinge (N m s/rad).
pub const HINGE_DAMPING: f32 = 0.02;

/// The turn-tap task.
#[derive(Debug, Clone)]
pub struct TurnTap {
    post: RigidBodyHandle,
    lever: RigidBodyHandle,
    hinge: ImpulseJointHandle,
}

impl Default for TurnTap {
    fn default() -> Self {
        TurnTap {
            post: RigidBodyHandle::invalid(),
            lever: RigidBodyHandle::invalid(),
            hinge: ImpulseJointHandle::invalid(),
        }
    }
}

impl TurnTap {
    /// The lever body (valid after reset); its origin is on the tap axis, local x along the
    /// lever.
    pub fn lever(&self) -> RigidBodyHandle {
        self.lever
    }

    /// How far the lever has turned from its start (rad, counter-clockwise positive).
    pub fn angle(&self, world: &World) -> Result<f32, SimError> {
        world.joint_position(self.hinge)
    }
}

/// Height of the lever centre line (m).
fn lever_z() -> f32 {
    POST_HEIGHT + LEVER_HALF.z
}

impl Task for TurnTap {
    const ID: &'static str = "turn_tap-v0";
    const MAX_STEPS: usize = 200;
    const OBS_FIELDS: &'static [(&'static str, usize)] =
        &[("lever_pos", 3), ("lever_quat", 4), ("tap_angle", 1)];

    fn build(&mut self, world: &mut World, rng: &mut ChaCha8Rng) -> Result<GripperStart, SimError> {
        world.add_table();
        let x = uniform(rng, 0.0, 0.15);
        let y = uniform(rng, -0.15, 0.15);
        let theta0 = uniform(rng, -PI, PI);
        let half_h = 0.5 * POST_HEIGHT;
        self.post = world
            .add_cylinder(
                BodyKind::Fixed,
                Pose::from_translation(Vec3::new(x, y, half_h)),
                half_h,
                POST_RADIUS,
                Material::default(),
            )
            .0;
        let axis_point = Vec3::new(x, y, lever_z());
        let lever_pose = Pose::from_parts(axis_point, Quat::from_rotation_z(theta0));
        self.lever = world.add_body(BodyKind::Dynamic, lever_pose);
        world.add_collider(
            self.lever,
            Shape::Box(LEVER_HALF),
            Pose::from_translation(Vec3::new(LEVER_HALF.x, 0.0, 0.0)),
            Material::with_mass(0.08),
        );
        world.add_collider(
            self.lever,
            Shape::Cylinder {
                half_height: LEVER_HALF.z,
                radius: POST_RADIUS,
            },
            Pose::IDENTITY,
            Material::with_mass(0.04),
        );
        // Revolute joints turn about their frame's x axis: map x onto world z. Frame 2 is the
        // same world frame expressed in the lever's (yawed) local coordinates, so the joint
        // angle starts at 0 whatever theta0 is.
        let x_to_z = Quat::from_rotation_y(-FRAC_PI_2);
        let world_frame = Pose::from_parts(axis_point, x_to_z);
        let post_pose = world.pose(self.post)?;
        let frame1 = post_pose.inverse() * world_frame;
        let frame2 = lever_pose.inverse() * world_frame;
        self.hinge = world.add_revolute(
            self.post,
            self.lever,
            JointSpec::new(frame1, frame2)
                .limits(-0.2, 2.4)
                .motor(MotorSpec {
                    target_pos: 0.0,
                    target_vel: 0.0,
                    stiffness: 0.0,
                    damping: HINGE_DAMPING,
                    max_force: 1.0,
                }),
        );
        Ok(default_start(rng, 0.0))
    }

    fn observe(&self, world: &World, _g: &Gripper, out: &mut Vec<f32>) -> Result<(), SimError> {
        let p = world.pose(self.lever)?;
        out.extend_from_slice(&p.translation.to_array());
        out.extend_from_slice(&p.rotation.to_array());
        out.push(self.angle(world)?);
        Ok(())
    }

    fn success(&self, world: &World, _g: &Gripper) -> Result<bool, SimError> {
        let w = world.velocity(self.lever)?.1.length();
        Ok(self.angle(world)? >= SUCCESS_ANGLE && w < REST_ANG_SPEED)
    }

    fn expert(&self, ctx: &ExpertContext<'_>) -> Option<Box<dyn Expert>> {
        let lever = ctx.world.pose(self.lever).ok()?;
        let centre = lever.translation;
        let theta0 = yaw_of(lever.rotation);
        let theta1 = theta0 + TURN_ANGLE;
        // Palm x along the lever, jaws (palm y) across it. Either of the two yaws works; take
        // the one nearer the start, then keep the same offset through the turn.
        let yaw0 = nearest_yaw(theta0, PI, yaw_of(ctx.gripper.target_quat()));
        let yaw1 = yaw0 + TURN_ANGLE;
        let radial = |t: f32| Vec3::new(t.cos(), t.sin(), 0.0);
        let grasp = centre + radial(theta0) * GRASP_RADIUS;
        let turned = centre + radial(theta1) * GRASP_RADIUS;
        // Orbit about the tap axis; the planner slerps the yaw in step with the arc angle, so
        // the grasp stays fixed relative to the lever.
        let arc = Path::Arc {
            center: centre,
            axis: Vec3::Z,
        };
        let plan = vec![
            PlanStep::Move(
                Move::to(grasp, top_down(yaw0))
                    .path(Path::from_above(0.12))
                    .rot_share(0.6),
            ),
            PlanStep::Grip(1.0),
            PlanStep::Move(Move::to(turned, top_down(yaw1)).path(arc)),
            // Let go at the turned pose: a held lever chatters between the kinematic palm and
            // the hinge (up to 0.3 rad/s of jitter on some seeds), a released one comes to rest.
            PlanStep::Grip(0.0),
        ];
        WaypointExpert::for_plan(ctx, plan)
    }
}
