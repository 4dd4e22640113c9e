//! `lift_cube`: grasp a 4 cm cube lying at a seeded random position and yaw, by friction, and
//! lift it 10 cm (robomimic "Lift", RLBench "pick up cup"). Success when the cube centre is 10 cm
//! above its resting height and both fingers touch it. Two keyposes: the grasp (gripper closes)
//! and the lifted pose.

use rand_chacha::ChaCha8Rng;
use segbench_core::Expert;

use super::{add_resting_cube, approach_and_close, cube_grasp, default_start, uniform};
use crate::expert::{Move, PlanStep, WaypointExpert};
use crate::sim::{Gripper, GripperStart, RigidBodyHandle, SimError, Vec3, World};
use crate::task::{ExpertContext, Task};

/// Cube half size (m).
pub const CUBE_HALF: f32 = 0.02;
/// Required lift of the cube centre above its resting height (m).
pub const LIFT_HEIGHT: f32 = 0.10;
/// How far above the cube centre the TCP grasps (keeps the fingertips off the table).
pub const GRASP_OFFSET: f32 = 0.004;

/// The lift-cube task.
#[derive(Debug, Clone)]
pub struct LiftCube {
    cube: RigidBodyHandle,
}

impl Default for LiftCube {
    fn default() -> Self {
        LiftCube {
            cube: RigidBodyHandle::invalid(),
        }
    }
}

impl LiftCube {
    /// The cube body (valid after reset).
    pub fn cube(&self) -> RigidBodyHandle {
        self.cube
    }
}

impl Task for LiftCube {
    const ID: &'static str = "lift_cube-v0";
    const MAX_STEPS: usize = 150;
    const OBS_FIELDS: &'static [(&'static str, usize)] = &[("object_pos", 3), ("object_quat", 4)];

    fn build(&mut self, world: &mut World, rng: &mut ChaCha8Rng) -> Result<GripperStart, SimError> {
        world.add_table();
        let x = uniform(rng, -0.12, 0.12);
        let y = uniform(rng, -0.12, 0.12);
        let yaw = uniform(rng, -std::f32::consts::PI, std::f32::consts::PI);
        self.cube = add_resting_cube(world, Vec3::new(x, y, 0.0), CUBE_HALF, yaw, 0.1);
        Ok(default_start(rng, 0.0))
    }

    fn observe(&self, world: &World, _g: &Gripper, out: &mut Vec<f32>) -> Result<(), SimError> {
        let p = world.pose(self.cube)?;
        out.extend_from_slice(&p.translation.to_array());
        out.extend_from_slice(&p.rotation.to_array());
        Ok(())
    }

    fn success(&self, world: &World, g: &Gripper) -> Result<bool, SimError> {
        let z = world.pos(self.cube)?.z;
        Ok(z > CUBE_HALF + LIFT_HEIGHT && g.is_grasping(world, self.cube))
    }

    fn expert(&self, ctx: &ExpertContext<'_>) -> Option<Box<dyn Expert>> {
        let cube = ctx.world.pose(self.cube).ok()?;
        let (grasp, q) = cube_grasp(ctx, cube, GRASP_OFFSET);
        let lifted = grasp + Vec3::new(0.0, 0.0, LIFT_HEIGHT + 0.03);
        let [approach, close] = approach_and_close(grasp, q);
        let plan = vec![approach, close, PlanStep::Move(Move::to(lifted, q))];
        WaypointExpert::for_plan(ctx, plan)
    }
}
