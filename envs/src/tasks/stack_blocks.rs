//! `stack_blocks`: pick up block A (4 cm) and stack it on block B (5 cm), both at seeded random
//! positions and yaws (the RLBench "stack blocks" family). Success when A rests on top of B
//! (centres within 2 cm in xy, A at B's top height, A touching B) and the gripper has let go.
//! Two keyposes: grasp A (close), release on B (open).

use rand_chacha::ChaCha8Rng;
use segbench_core::Expert;

use super::{
    add_resting_cube, approach_and_close, cube_grasp, default_start, separated_xy, uniform,
};
use crate::expert::{Move, Path, PlanStep, WaypointExpert};
use crate::sim::{Gripper, GripperStart, RigidBodyHandle, SimError, Vec3, World};
use crate::task::{ExpertContext, Task};

/// Half size of the block that is picked (m).
pub const A_HALF: f32 = 0.02;
/// Half size of the base block (m).
pub const B_HALF: f32 = 0.025;
/// Largest xy offset between the two block centres that counts as stacked (m).
pub const STACK_TOLERANCE: f32 = 0.02;
/// TCP height above block A's centre when grasping.
pub const GRASP_OFFSET: f32 = 0.004;

/// The stack-blocks task.
#[derive(Debug, Clone)]
pub struct StackBlocks {
    a: RigidBodyHandle,
    b: RigidBodyHandle,
}

impl Default for StackBlocks {
    fn default() -> Self {
        StackBlocks {
            a: RigidBodyHandle::invalid(),
            b: RigidBodyHandle::invalid(),
        }
    }
}

impl StackBlocks {
    /// The picked block A and the base block B.
    pub fn blocks(&self) -> (RigidBodyHandle, RigidBodyHandle) {
        (self.a, self.b)
    }
}

impl Task for StackBlocks {
    const ID: &'static str = "stack_blocks-v0";
    const MAX_STEPS: usize = 250;
    const OBS_FIELDS: &'static [(&'static str, usize)] = &[
        ("object_pos", 3),
        ("object_quat", 4),
        ("base_pos", 3),
        ("base_quat", 4),
    ];

    fn build(&mut self, world: &mut World, rng: &mut ChaCha8Rng) -> Result<GripperStart, SimError> {
        world.add_table();
        let lo = Vec3::new(-0.15, -0.15, 0.0);
        let hi = Vec3::new(0.15, 0.15, 0.0);
        let xy = separated_xy(rng, 2, lo, hi, 0.12);
        let pi = std::f32::consts::PI;
        let yaw_a = uniform(rng, -pi, pi);
        let yaw_b = uniform(rng, -pi, pi);
        self.a = add_resting_cube(world, xy[0], A_HALF, yaw_a, 0.1);
        self.b = add_resting_cube(world, xy[1], B_HALF, yaw_b, 0.3);
        Ok(default_start(rng, 0.0))
    }

    fn observe(&self, world: &World, _g: &Gripper, out: &mut Vec<f32>) -> Result<(), SimError> {
        for body in [self.a, self.b] {
            let p = world.pose(body)?;
            out.extend_from_slice(&p.translation.to_array());
            out.extend_from_slice(&p.rotation.to_array());
        }
        Ok(())
    }

    fn success(&self, world: &World, g: &Gripper) -> Result<bool, SimError> {
        let a = world.pos(self.a)?;
        let b = world.pos(self.b)?;
        let (v, _) = world.velocity(self.a)?;
        let aligned = Vec3::new(a.x - b.x, a.y - b.y, 0.0).length() < STACK_TOLERANCE;
        let on_top = (a.z - (b.z + B_HALF + A_HALF)).abs() < 0.006;
        Ok(aligned
            && on_top
            && v.length() < 0.05
            && world.bodies_touch(self.a, self.b)
            && g.fingers_touching(world, self.a) == 0)
    }

    fn expert(&self, ctx: &ExpertContext<'_>) -> Option<Box<dyn Expert>> {
        let a = ctx.world.pose(self.a).ok()?;
        let b = ctx.world.pos(self.b).ok()?;
        let (grasp, q) = cube_grasp(ctx, a, GRASP_OFFSET);
        // Release 4 mm above the resting height on B.
        let place = Vec3::new(b.x, b.y, b.z + B_HALF + A_HALF + GRASP_OFFSET + 0.004);
        let [approach, close] = approach_and_close(grasp, q);
        let plan = vec![
            approach,
            close,
            PlanStep::Move(Move::to(place, q).path(Path::up_over_down(0.12, 0.1))),
            PlanStep::Grip(0.0),
        ];
        WaypointExpert::for_plan(ctx, plan)
    }
}
