//! `reach_target`: move the end effector to a red target sphere placed at a seeded random
//! position (RLBench "reach target"). Success when the TCP is within 2 cm of the target centre.
//! One keypose: the target itself.

use rand_chacha::ChaCha8Rng;
use segbench_core::Expert;

use super::{default_start, uniform_vec};
use crate::expert::{Move, PlanStep, WaypointExpert};
use crate::sim::{Gripper, GripperStart, RigidBodyHandle, SimError, Vec3, World};
use crate::task::{ExpertContext, Task};

/// Success radius around the target centre (m).
pub const SUCCESS_RADIUS: f32 = 0.02;

/// The reach-target task.
#[derive(Debug, Clone)]
pub struct ReachTarget {
    target: RigidBodyHandle,
}

impl Default for ReachTarget {
    fn default() -> Self {
        ReachTarget {
            target: RigidBodyHandle::invalid(),
        }
    }
}

impl Task for ReachTarget {
    const ID: &'static str = "reach_target-v0";
    const MAX_STEPS: usize = 100;
    const OBS_FIELDS: &'static [(&'static str, usize)] = &[("target_pos", 3)];

    fn build(&mut self, world: &mut World, rng: &mut ChaCha8Rng) -> Result<GripperStart, SimError> {
        world.add_table();
        let p = uniform_vec(
            rng,
            Vec3::new(-0.15, -0.15, 0.05),
            Vec3::new(0.15, 0.15, 0.3),
        );
        self.target = world.add_marker(p, SUCCESS_RADIUS);
        Ok(default_start(rng, 0.0))
    }

    fn observe(&self, world: &World, _g: &Gripper, out: &mut Vec<f32>) -> Result<(), SimError> {
        out.extend_from_slice(&world.pos(self.target)?.to_array());
        Ok(())
    }

    fn success(&self, world: &World, g: &Gripper) -> Result<bool, SimError> {
        let d = (g.tcp_pose(world)?.translation - world.pos(self.target)?).length();
        Ok(d < SUCCESS_RADIUS)
    }

    fn expert(&self, ctx: &ExpertContext<'_>) -> Option<Box<dyn Expert>> {
        let target = ctx.world.pos(self.target).ok()?;
        let plan = vec![PlanStep::Move(Move::to(target, ctx.gripper.target_quat()))];
        WaypointExpert::for_plan(ctx, plan)
    }
}
