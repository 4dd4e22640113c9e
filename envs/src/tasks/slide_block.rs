//! `slide_block`: push a 5 cm block along the table into a target region 12-18 cm away in a
//! seeded random direction, without grasping (RLBench "slide block to target"). The gripper
//! starts closed and pushes with the outer face of one finger, turned so the push runs along
//! the jaw axis (that finger then sits on its joint stop and cannot give way). Success when the
//! block centre is within 2.5 cm of the target centre. Two keyposes: behind the block, push end.

use rand_chacha::ChaCha8Rng;
use segbench_core::Expert;

use super::{default_start, uniform};
use crate::expert::{Move, Path, PlanStep, WaypointExpert};
use crate::sim::{
    BodyKind, Gripper, GripperStart, Material, Pose, Quat, RigidBodyHandle, SimError, Vec3, World,
};
use crate::task::{ExpertContext, Task};

/// Block half size (m).
pub const BLOCK_HALF: f32 = 0.025;
/// Target region half size (m).
pub const TARGET_HALF: f32 = 0.03;
/// Largest xy distance of the block centre from the target centre that counts as done (m).
pub const SLIDE_TOLERANCE: f32 = 0.025;
/// TCP height while pushing: fingertips 1.6 cm above the table, palm 6 mm above the block top.
pub const PUSH_HEIGHT: f32 = 0.036;

/// The slide-block task.
#[derive(Debug, Clone)]
pub struct SlideBlock {
    block: RigidBodyHandle,
    target: RigidBodyHandle,
}

impl Default for SlideBlock {
    fn default() -> Self {
        SlideBlock {
            block: RigidBodyHandle::invalid(),
            target: RigidBodyHandle::invalid(),
        }
    }
}

impl SlideBlock {
    /// The pushed block.
    pub fn block(&self) -> RigidBodyHandle {
        self.block
    }
}

impl Task for SlideBlock {
    const ID: &'static str = "slide_block-v0";
    const MAX_STEPS: usize = 200;
    const OBS_FIELDS: &'static [(&'static str, usize)] =
        &[("object_pos", 3), ("object_quat", 4), ("target_pos", 3)];

    fn build(&mut self, world: &mut World, rng: &mut ChaCha8Rng) -> Result<GripperStart, SimError> {
        world.add_table();
        let pi = std::f32::consts::PI;
        let block = Vec3::new(uniform(rng, -0.1, 0.1), uniform(rng, -0.1, 0.1), 0.0);
        // Draw directions until the target stays inside the reachable square.
        let mut target = block;
        for _ in 0..1000 {
            let dir = uniform(rng, -pi, pi);
            let dist = uniform(rng, 0.12, 0.18);
            target = block + Vec3::new(dir.cos(), dir.sin(), 0.0) * dist;
            if target.x.abs() <= 0.2 && target.y.abs() <= 0.2 {
                break;
            }
        }
        let yaw = uniform(rng, -pi, pi);
        self.target = world
            .add_box(
                BodyKind::Fixed,
                Pose::from_translation(target + Vec3::new(0.0, 0.0, 0.001)),
                Vec3::new(TARGET_HALF, TARGET_HALF, 0.001),
                Material::sensor(),
            )
            .0;
        let pose = Pose::from_parts(
            block + Vec3::new(0.0, 0.0, BLOCK_HALF),
            Quat::from_rotation_z(yaw),
        );
        self.block = world
            .add_box(
                BodyKind::Dynamic,
                pose,
                Vec3::splat(BLOCK_HALF),
                Material::with_mass(0.2),
            )
            .0;
        Ok(default_start(rng, 1.0))
    }

    fn observe(&self, world: &World, _g: &Gripper, out: &mut Vec<f32>) -> Result<(), SimError> {
        let p = world.pose(self.block)?;
        out.extend_from_slice(&p.translation.to_array());
        out.extend_from_slice(&p.rotation.to_array());
        let t = world.pos(self.target)?;
        out.extend_from_slice(&[t.x, t.y, 0.0]);
        Ok(())
    }

    fn success(&self, world: &World, _g: &Gripper) -> Result<bool, SimError> {
        let b = world.pos(self.block)?;
        let t = world.pos(self.target)?;
        Ok(
            Vec3::new(b.x - t.x, b.y - t.y, 0.0).length() < SLIDE_TOLERANCE
                && b.z < BLOCK_HALF + 0.005,
        )
    }

    fn expert(&self, ctx: &ExpertContext<'_>) -> Option<Box<dyn Expert>> {
        let block = ctx.world.pos(self.block).ok()?;
        let target = ctx.world.pos(self.target).ok()?;
        let d = Vec3::new(target.x - block.x, target.y - block.y, 0.0);
        let u = d.normalize_or_zero();
        if u == Vec3::ZERO {
            return None;
        }
        // Palm +y along the push: the +y finger leads and presses on its closing stop. A closed
        // gripper's leading face is 2 finger thicknesses from the TCP.
        let yaw = u.y.atan2(u.x) - std::f32::consts::FRAC_PI_2;
        let q = Quat::from_rotation_z(yaw);
        let face = 2.0 * ctx.gripper.config().finger_half.y;
        // The block's half extent along u depends on its yaw; the circumradius keeps the fingers
        // clear while coming down, the face distance sets where the push ends.
        let clear = BLOCK_HALF * std::f32::consts::SQRT_2 + face + 0.012;
        let behind = Vec3::new(block.x, block.y, PUSH_HEIGHT) - u * clear;
        let end = Vec3::new(target.x, target.y, PUSH_HEIGHT) - u * (BLOCK_HALF + face);
        let plan = vec![
            PlanStep::Move(
                Move::to(behind, q)
                    .path(Path::from_above(0.1))
                    .rot_share(0.6),
            ),
            PlanStep::Move(Move::to(end, q).speed(0.08)),
        ];
        WaypointExpert::for_plan(ctx, plan)
    }
}
