//! `place_on_target`: pick up a 4 cm cube and put it down on a square target pad (the paper's
//! real-world "Cube" task, robomimic "Can"-like pick and place). Cube, pad and cube yaw are
//! seeded. Success when the cube rests on the table with its centre within 3 cm of the pad
//! centre and no finger touches it (released). Two keyposes: grasp (close), place (open).

use rand_chacha::ChaCha8Rng;
use segbench_core::Expert;

use super::{
    add_resting_cube, approach_and_close, cube_grasp, default_start, separated_xy, uniform,
};
use crate::expert::{Move, Path, PlanStep, WaypointExpert};
use crate::sim::{
    BodyKind, Gripper, GripperStart, Material, Pose, RigidBodyHandle, SimError, Vec3, World,
};
use crate::task::{ExpertContext, Task};

/// Cube half size (m).
pub const CUBE_HALF: f32 = 0.02;
/// Target pad half size (m).
pub const PAD_HALF: f32 = 0.04;
/// Largest xy distance of the cube centre from the pad centre that counts as placed (m).
pub const PLACE_TOLERANCE: f32 = 0.03;
/// TCP height above the cube centre when grasping (fingertips stay off the table).
pub const GRASP_OFFSET: f32 = 0.004;

/// The place-on-target task.
#[derive(Debug, Clone)]
pub struct PlaceOnTarget {
    cube: RigidBodyHandle,
    pad: RigidBodyHandle,
}

impl Default for PlaceOnTarget {
    fn default() -> Self {
        PlaceOnTarget {
            cube: RigidBodyHandle::invalid(),
            pad: RigidBodyHandle::invalid(),
        }
    }
}

impl PlaceOnTarget {
    /// The cube body.
    pub fn cube(&self) -> RigidBodyHandle {
        self.cube
    }
}

impl Task for PlaceOnTarget {
    const ID: &'static str = "place_on_target-v0";
    const MAX_STEPS: usize = 250;
    const OBS_FIELDS: &'static [(&'static str, usize)] =
        &[("object_pos", 3), ("object_quat", 4), ("target_pos", 3)];

    fn build(&mut self, world: &mut World, rng: &mut ChaCha8Rng) -> Result<GripperStart, SimError> {
        world.add_table();
        let lo = Vec3::new(-0.15, -0.15, 0.0);
        let hi = Vec3::new(0.15, 0.15, 0.0);
        let xy = separated_xy(rng, 2, lo, hi, 0.12);
        let yaw = uniform(rng, -std::f32::consts::PI, std::f32::consts::PI);
        // The pad is a thin sensor marker: it shows the target without changing the contact.
        self.pad = world
            .add_box(
                BodyKind::Fixed,
                Pose::from_translation(xy[1] + Vec3::new(0.0, 0.0, 0.001)),
                Vec3::new(PAD_HALF, PAD_HALF, 0.001),
                Material::sensor(),
            )
            .0;
        self.cube = add_resting_cube(world, xy[0], CUBE_HALF, yaw, 0.1);
        Ok(default_start(rng, 0.0))
    }

    fn observe(&self, world: &World, _g: &Gripper, out: &mut Vec<f32>) -> Result<(), SimError> {
        let p = world.pose(self.cube)?;
        out.extend_from_slice(&p.translation.to_array());
        out.extend_from_slice(&p.rotation.to_array());
        let t = world.pos(self.pad)?;
        out.extend_from_slice(&[t.x, t.y, 0.0]);
        Ok(())
    }

    fn success(&self, world: &World, g: &Gripper) -> Result<bool, SimError> {
        let c = world.pos(self.cube)?;
        let t = world.pos(self.pad)?;
        let (v, _) = world.velocity(self.cube)?;
        let on_pad = Vec3::new(c.x - t.x, c.y - t.y, 0.0).length() < PLACE_TOLERANCE;
        let resting = c.z < CUBE_HALF + 0.005 && v.length() < 0.05;
        Ok(on_pad && resting && g.fingers_touching(world, self.cube) == 0)
    }

    fn expert(&self, ctx: &ExpertContext<'_>) -> Option<Box<dyn Expert>> {
        let cube = ctx.world.pose(self.cube).ok()?;
        let pad = ctx.world.pos(self.pad).ok()?;
        let (grasp, q) = cube_grasp(ctx, cube, GRASP_OFFSET);
        // Release 4 mm above resting height: the cube drops gently instead of being pushed in.
        let place = Vec3::new(pad.x, pad.y, grasp.z + 0.004);
        let [approach, close] = approach_and_close(grasp, q);
        let plan = vec![
            approach,
            close,
            PlanStep::Move(Move::to(place, q).path(Path::up_over_down(0.12, 0.12))),
            PlanStep::Grip(0.0),
        ];
        WaypointExpert::for_plan(ctx, plan)
    }
}
