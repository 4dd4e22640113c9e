//! `package`: carry a flat package into an open container with a tall post standing between
//! them (the paper's real-world "Package" task, the multi-modality test). The post blocks the
//! direct path, so there are two equally valid ways around it, left (+y) or right (-y); the
//! expert picks one with probability 1/2 from the episode seed ([`approach_side`]), so the
//! demonstrations split about evenly between two genuinely different trajectories for the same
//! observation, and averaging the two modes drives into the post. Success: the package lies
//! inside the container (all four bottom corners within the inner walls, below the rim), at
//! rest, released. Three keyposes: the grasp (gripper closes), the side waypoint beside the
//! post (where the modes differ) and the drop pose above the container (gripper opens).

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use segbench_core::Expert;

use super::uniform;
use crate::expert::{
    expert_rng, nearest_yaw, top_down, yaw_of, Move, Path, PlanStep, WaypointExpert,
};
use crate::sim::{
    BodyKind, Gripper, GripperStart, Material, Pose, Quat, RigidBodyHandle, Shape, SimError, Vec3,
    World,
};
use crate::task::{ExpertContext, Task};

/// Package half extents (m): a flat box gripped across its short side.
pub const PACKAGE_HALF: Vec3 = Vec3::new(0.05, 0.025, 0.012);
/// Inner half extents of the container floor (m).
pub const CONTAINER_INNER: Vec3 = Vec3::new(0.09, 0.07, 0.0);
/// Container wall height above the table (m).
pub const WALL_HEIGHT: f32 = 0.05;
/// Container floor thickness (m).
pub const FLOOR_THICKNESS: f32 = 0.008;
/// Half extents of the post between package and container (m).
pub const POST_HALF: Vec3 = Vec3::new(0.025, 0.025, 0.125);
/// Lateral offset of the side waypoint from the post centre (m).
pub const SIDE_OFFSET: f32 = 0.20;
/// TCP height while passing the post (m).
pub const CARRY_HEIGHT: f32 = 0.14;
/// Height of the package bottom above the rim when it is released (m).
pub const DROP_CLEARANCE: f32 = 0.015;
/// How far above the package centre the TCP grasps: the fingertips, 2 cm below the TCP, stay
/// 4 mm above the table (fingers pressed into the table can fling the object on the lift).
pub const GRASP_OFFSET: f32 = 0.012;
/// Package speed below which it counts as at rest (m/s).
pub const REST_SPEED: f32 = 0.02;

/// Salt of the expert's mode draw.
const MODE_SALT: u64 = 0x7061_636b_6167_6521;

/// Which way the expert goes around the post.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Side {
    /// Around the +y side of the post (left, seen from the robot at -x).
    Left,
    /// Around the -y side of the post.
    Right,
}

impl Side {
    /// +1 for [`Side::Left`], -1 for [`Side::Right`].
    pub fn sign(self) -> f32 {
        match self {
            Side::Left => 1.0,
            Side::Right => -1.0,
        }
    }
}

/// The approach side the expert demonstrates for episode `seed`: each with probability 1/2,
/// independent of the scene draws.
pub fn approach_side(seed: u64) -> Side {
    if expert_rng(seed, MODE_SALT).random_bool(0.5) {
        Side::Left
    } else {
        Side::Right
    }
}

/// The package task.
#[derive(Debug, Clone)]
pub struct Package {
    package: RigidBodyHandle,
    container: RigidBodyHandle,
    post: RigidBodyHandle,
}

impl Default for Package {
    fn default() -> Self {
        Package {
            package: RigidBodyHandle::invalid(),
            container: RigidBodyHandle::invalid(),
            post: RigidBodyHandle::invalid(),
        }
    }
}

impl Package {
    /// The package body (valid after reset).
    pub fn package(&self) -> RigidBodyHandle {
        self.package
    }

    /// The container body; its origin is the floor centre at table level.
    pub fn container(&self) -> RigidBodyHandle {
        self.container
    }

    /// The post between package and container.
    pub fn post(&self) -> RigidBodyHandle {
        self.post
    }

    /// Whether the package lies within the container's inner walls and below the rim.
    pub fn package_inside(&self, world: &World) -> Result<bool, SimError> {
        let p = world.pose(self.package)?;
        let c = world.pose(self.container)?;
        let inside = [(-1.0f32, -1.0f32), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)]
            .iter()
            .all(|&(sx, sy)| {
                let corner = p.transform_point(Vec3::new(
                    sx * PACKAGE_HALF.x,
                    sy * PACKAGE_HALF.y,
                    -PACKAGE_HALF.z,
                ));
                let local = c.inverse_transform_point(corner);
                local.x.abs() < CONTAINER_INNER.x && local.y.abs() < CONTAINER_INNER.y
            });
        Ok(inside && p.translation.z < WALL_HEIGHT)
    }
}

impl Task for Package {
    const ID: &'static str = "package-v0";
    const MAX_STEPS: usize = 250;
    const OBS_FIELDS: &'static [(&'static str, usize)] = &[
        ("object_pos", 3),
        ("object_quat", 4),
        ("container_pos", 3),
        ("obstacle_pos", 3),
    ];

    fn build(&mut self, world: &mut World, rng: &mut ChaCha8Rng) -> Result<GripperStart, SimError> {
        world.add_table();
        let pkg = Vec3::new(
            uniform(rng, -0.22, -0.17),
            uniform(rng, -0.05, 0.05),
            PACKAGE_HALF.z,
        );
        let yaw = uniform(rng, -0.25, 0.25);
        let box_c = Vec3::new(uniform(rng, 0.16, 0.21), uniform(rng, -0.05, 0.05), 0.0);
        let post = 0.5 * (pkg + box_c);

        self.package = world
            .add_box(
                BodyKind::Dynamic,
                Pose::from_parts(pkg, Quat::from_rotation_z(yaw)),
                PACKAGE_HALF,
                Material::with_mass(0.15),
            )
            .0;

        self.container = world.add_body(BodyKind::Fixed, Pose::from_translation(box_c));
        let t = 0.005;
        let h = 0.5 * WALL_HEIGHT;
        let parts = [
            (
                Vec3::new(
                    CONTAINER_INNER.x + 2.0 * t,
                    CONTAINER_INNER.y + 2.0 * t,
                    0.5 * FLOOR_THICKNESS,
                ),
                Vec3::new(0.0, 0.0, 0.5 * FLOOR_THICKNESS),
            ),
            (
                Vec3::new(t, CONTAINER_INNER.y + 2.0 * t, h),
                Vec3::new(CONTAINER_INNER.x + t, 0.0, h),
            ),
            (
                Vec3::new(t, CONTAINER_INNER.y + 2.0 * t, h),
                Vec3::new(-CONTAINER_INNER.x - t, 0.0, h),
            ),
            (
                Vec3::new(CONTAINER_INNER.x, t, h),
                Vec3::new(0.0, CONTAINER_INNER.y + t, h),
            ),
            (
                Vec3::new(CONTAINER_INNER.x, t, h),
                Vec3::new(0.0, -CONTAINER_INNER.y - t, h),
            ),
        ];
        for (half, at) in parts {
            world.add_collider(
                self.container,
                Shape::Box(half),
                Pose::from_translation(at),
                Material::default(),
            );
        }

        self.post = world
            .add_box(
                BodyKind::Fixed,
                Pose::from_translation(Vec3::new(post.x, post.y, POST_HALF.z)),
                POST_HALF,
                Material::default(),
            )
            .0;

        // Start above the package side of the post (a start over the post would put the
        // fingers inside it).
        let noise = Vec3::new(
            uniform(rng, -0.02, 0.02),
            uniform(rng, -0.02, 0.02),
            uniform(rng, -0.02, 0.02),
        );
        Ok(GripperStart {
            pos: Vec3::new(-0.12, 0.0, 0.25) + noise,
            quat: Quat::IDENTITY,
            gripper: 0.0,
        })
    }

    fn observe(&self, world: &World, _g: &Gripper, out: &mut Vec<f32>) -> Result<(), SimError> {
        let p = world.pose(self.package)?;
        out.extend_from_slice(&p.translation.to_array());
        out.extend_from_slice(&p.rotation.to_array());
        out.extend_from_slice(&world.pos(self.container)?.to_array());
        out.extend_from_slice(&world.pos(self.post)?.to_array());
        Ok(())
    }

    fn success(&self, world: &World, g: &Gripper) -> Result<bool, SimError> {
        let speed = world.velocity(self.package)?.0.length();
        Ok(self.package_inside(world)? && speed < REST_SPEED && !g.touches(world, self.package))
    }

    fn expert(&self, ctx: &ExpertContext<'_>) -> Option<Box<dyn Expert>> {
        self.expert_with_side(ctx, approach_side(ctx.seed))
    }
}

impl Package {
    /// The expert for the episode in `ctx`, going around the post on `side` (the registered
    /// expert uses [`approach_side`] of the seed). Both sides solve every scene, so two
    /// experts built from the same reset demonstrate the two modes for one observation.
    pub fn expert_with_side(&self, ctx: &ExpertContext<'_>, side: Side) -> Option<Box<dyn Expert>> {
        let pkg = ctx.world.pose(self.package).ok()?;
        let box_c = ctx.world.pos(self.container).ok()?;
        let post = ctx.world.pos(self.post).ok()?;
        let grasp_yaw = nearest_yaw(
            yaw_of(pkg.rotation),
            std::f32::consts::PI,
            yaw_of(ctx.gripper.target_quat()),
        );
        // Carry the package square to the container: the nearest yaw that is a multiple of pi.
        let place_yaw = nearest_yaw(0.0, std::f32::consts::PI, grasp_yaw);
        let grasp = pkg.translation + Vec3::new(0.0, 0.0, GRASP_OFFSET);
        let via = Vec3::new(post.x, post.y + side.sign() * SIDE_OFFSET, CARRY_HEIGHT);
        let tcp_above_bottom = GRASP_OFFSET + PACKAGE_HALF.z;
        let drop = Vec3::new(
            box_c.x,
            box_c.y,
            WALL_HEIGHT + DROP_CLEARANCE + tcp_above_bottom,
        );
        let plan = vec![
            PlanStep::Move(
                Move::to(grasp, top_down(grasp_yaw))
                    .path(Path::from_above(0.10))
                    .rot_share(0.6),
            ),
            PlanStep::Grip(1.0),
            // Lift while already swinging out to the chosen side, so the package and the palm
            // pass the post with room to spare.
            PlanStep::Move(Move::to(via, top_down(place_yaw)).path(Path::Curve {
                depart: Vec3::new(0.0, side.sign() * 0.06, 0.06),
                approach: Vec3::ZERO,
            })),
            PlanStep::Move(Move::to(drop, top_down(place_yaw)).path(Path::from_above(0.04))),
            PlanStep::Grip(0.0),
        ];
        WaypointExpert::for_plan(ctx, plan)
    }
}
