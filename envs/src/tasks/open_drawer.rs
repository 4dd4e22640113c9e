//! `open_drawer`: grip the bar handle of a drawer in a fixed cabinet and pull the drawer open
//! (RLBench "open drawer"). The cabinet stands at a seeded position and yaw; the drawer slides
//! on a prismatic joint with light viscous damping (heavy, strongly damped drawers need more
//! pull than a friction grasp holds). The handle is a horizontal bar on two posts, gripped from
//! above with the jaws closing along the pull axis, so the pull is carried by the rear finger's
//! contact normal rather than by friction. Success: the drawer is open by at least
//! [`SUCCESS_OPENING`] and has come to rest. Two keyposes: the grasp (gripper closes) and the
//! pulled pose.

use rand_chacha::ChaCha8Rng;
use segbench_core::Expert;

use super::{default_start, uniform};
use crate::expert::{nearest_yaw, top_down, yaw_of, Move, Path, PlanStep, WaypointExpert};
use crate::sim::{
    BodyKind, Gripper, GripperStart, ImpulseJointHandle, JointSpec, Material, MotorSpec, Pose,
    Quat, RigidBodyHandle, Shape, SimError, Vec3, World,
};
use crate::task::{ExpertContext, Task};

/// Cabinet body half extents (m); the cabinet's local frame has its origin at the centre of
/// the front face at table level, +x pointing into the cabinet.
pub const CABINET_HALF: Vec3 = Vec3::new(0.15, 0.15, 0.07);
/// Height of the handle bar centre above the table (m): just below the cabinet top, so the
/// palm (which reaches back over the cabinet) clears it.
pub const HANDLE_Z: f32 = 0.134;
/// Distance of the handle bar centre in front of the drawer face (m): leaves room for the
/// rear finger between bar and face when the gripper is fully open.
pub const HANDLE_STANDOFF: f32 = 0.075;
/// Half extents of the handle bar (m).
pub const HANDLE_BAR_HALF: Vec3 = Vec3::new(0.0075, 0.05, 0.0075);
/// Travel limit of the drawer (m).
pub const MAX_OPENING: f32 = 0.20;
/// How far the expert pulls (m).
pub const PULL_DISTANCE: f32 = 0.15;
/// Opening needed for success (m).
pub const SUCCESS_OPENING: f32 = 0.12;
/// Drawer speed below which it counts as at rest (m/s).
pub const REST_SPEED: f32 = 0.01;
/// Viscous damping of the drawer slide (N s/m).
pub const DRAWER_DAMPING: f32 = 3.0;

/// The open-drawer task.
#[derive(Debug, Clone)]
pub struct OpenDrawer {
    cabinet: RigidBodyHandle,
    drawer: RigidBodyHandle,
    slide: ImpulseJointHandle,
}

impl Default for OpenDrawer {
    fn default() -> Self {
        OpenDrawer {
            cabinet: RigidBodyHandle::invalid(),
            drawer: RigidBodyHandle::invalid(),
            slide: ImpulseJointHandle::invalid(),
        }
    }
}

impl OpenDrawer {
    /// The drawer body (valid after reset).
    pub fn drawer(&self) -> RigidBodyHandle {
        self.drawer
    }

    /// The cabinet body (valid after reset).
    pub fn cabinet(&self) -> RigidBodyHandle {
        self.cabinet
    }

    /// How far the drawer is open (m), 0 = closed.
    pub fn opening(&self, world: &World) -> Result<f32, SimError> {
        world.joint_position(self.slide)
    }

    /// World pose of the handle bar centre (rotation = the cabinet's yaw).
    pub fn handle_pose(&self, world: &World) -> Result<Pose, SimError> {
        Ok(world.pose(self.drawer)? * handle_local())
    }
}

/// The handle bar centre in the drawer's (= cabinet's) local frame.
fn handle_local() -> Pose {
    Pose::from_translation(Vec3::new(-HANDLE_STANDOFF, 0.0, HANDLE_Z))
}

impl Task for OpenDrawer {
    const ID: &'static str = "open_drawer-v0";
    const MAX_STEPS: usize = 200;
    const OBS_FIELDS: &'static [(&'static str, usize)] =
        &[("handle_pos", 3), ("handle_quat", 4), ("drawer_opening", 1)];

    fn build(&mut self, world: &mut World, rng: &mut ChaCha8Rng) -> Result<GripperStart, SimError> {
        world.add_table();
        let front_x = uniform(rng, 0.14, 0.22);
        let y = uniform(rng, -0.12, 0.12);
        let yaw = uniform(rng, -0.35, 0.35);
        let frame = Pose::from_parts(Vec3::new(front_x, y, 0.0), Quat::from_rotation_z(yaw));

        self.cabinet = world.add_body(BodyKind::Fixed, frame);
        world.add_collider(
            self.cabinet,
            Shape::Box(CABINET_HALF),
            Pose::from_translation(Vec3::new(CABINET_HALF.x, 0.0, CABINET_HALF.z)),
            Material::default(),
        );

        // The drawer starts closed, its frame coinciding with the cabinet's. It overlaps the
        // solid cabinet box; the joint disables contacts between the two.
        self.drawer = world.add_body(BodyKind::Dynamic, frame);
        let box_half = Vec3::new(0.12, 0.11, 0.048);
        world.add_collider(
            self.drawer,
            Shape::Box(box_half),
            Pose::from_translation(Vec3::new(box_half.x, 0.0, 0.088)),
            Material::with_mass(0.3),
        );
        world.add_collider(
            self.drawer,
            Shape::Box(HANDLE_BAR_HALF),
            handle_local(),
            Material::with_mass(0.05),
        );
        let post_half = Vec3::new(0.5 * HANDLE_STANDOFF, 0.005, 0.005);
        for side in [-1.0f32, 1.0] {
            world.add_collider(
                self.drawer,
                Shape::Box(post_half),
                Pose::from_translation(Vec3::new(-post_half.x, side * 0.045, HANDLE_Z)),
                Material::with_mass(0.02),
            );
        }

        // The free axis is the joint frame's x: turn it to point out of the cabinet (-x local),
        // so a positive joint position is the opening.
        let slide_frame = Pose::from_rotation(Quat::from_rotation_z(std::f32::consts::PI));
        self.slide = world.add_prismatic(
            self.cabinet,
            self.drawer,
            JointSpec::new(slide_frame, slide_frame)
                .limits(0.0, MAX_OPENING)
                .motor(MotorSpec {
                    target_pos: 0.0,
                    target_vel: 0.0,
                    stiffness: 0.0,
                    damping: DRAWER_DAMPING,
                    max_force: 5.0,
                }),
        );
        Ok(default_start(rng, 0.0))
    }

    fn observe(&self, world: &World, _g: &Gripper, out: &mut Vec<f32>) -> Result<(), SimError> {
        let h = self.handle_pose(world)?;
        out.extend_from_slice(&h.translation.to_array());
        out.extend_from_slice(&h.rotation.to_array());
        out.push(self.opening(world)?);
        Ok(())
    }

    fn success(&self, world: &World, _g: &Gripper) -> Result<bool, SimError> {
        let speed = world.velocity(self.drawer)?.0.length();
        Ok(self.opening(world)? >= SUCCESS_OPENING && speed < REST_SPEED)
    }

    fn expert(&self, ctx: &ExpertContext<'_>) -> Option<Box<dyn Expert>> {
        let handle = self.handle_pose(ctx.world).ok()?;
        let cabinet_yaw = yaw_of(handle.rotation);
        // Jaws (palm y) along the pull axis (cabinet x): palm yaw = cabinet yaw + 90 degrees.
        let yaw = nearest_yaw(
            cabinet_yaw + std::f32::consts::FRAC_PI_2,
            std::f32::consts::PI,
            yaw_of(ctx.gripper.target_quat()),
        );
        let q = top_down(yaw);
        let grasp = handle.translation;
        let pull_dir = handle.rotation * Vec3::NEG_X;
        let pulled = grasp + pull_dir * PULL_DISTANCE;
        let plan = vec![
            PlanStep::Move(
                Move::to(grasp, q)
                    .path(Path::from_above(0.12))
                    .rot_share(0.6),
            ),
            PlanStep::Grip(1.0),
            PlanStep::Move(Move::to(pulled, q).speed(0.08)),
        ];
        WaypointExpert::for_plan(ctx, plan)
    }
}
