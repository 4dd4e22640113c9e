//! `push_button`: press a spring-loaded button on a maroon base at a seeded random position
//! (RLBench "push button"). The cap rides a prismatic joint along -z with a preloaded spring
//! motor; success when it is pressed 1 cm. The gripper starts closed. Two keyposes: above the
//! button, pressed.

use std::f32::consts::FRAC_PI_2;

use rand_chacha::ChaCha8Rng;
use segbench_core::Expert;

use super::{default_start, uniform};
use crate::expert::{Move, PlanStep, WaypointExpert};
use crate::sim::{
    BodyKind, Gripper, GripperStart, ImpulseJointHandle, JointSpec, Material, MotorSpec, Pose,
    Quat, RigidBodyHandle, SimError, Vec3, World,
};
use crate::task::{ExpertContext, Task};

/// Base half extents (m); the base top is at z = 2 * BASE_HALF.z.
pub const BASE_HALF: Vec3 = Vec3::new(0.04, 0.04, 0.01);
/// Button cap radius and half height (m).
pub const CAP_RADIUS: f32 = 0.02;
/// Half height of the cap cylinder (m).
pub const CAP_HALF_HEIGHT: f32 = 0.01;
/// Cap travel from rest to the bottom stop (m).
pub const TRAVEL: f32 = 0.015;
/// Press depth that counts as pressed (m).
pub const PRESS_DEPTH: f32 = 0.01;
/// How deep the expert pushes (m), a little beyond the success depth.
pub const EXPERT_DEPTH: f32 = 0.0125;

/// The push-button task.
#[derive(Debug, Clone)]
pub struct PushButton {
    cap: RigidBodyHandle,
    joint: ImpulseJointHandle,
    cap_top: Vec3,
}

impl Default for PushButton {
    fn default() -> Self {
        PushButton {
            cap: RigidBodyHandle::invalid(),
            joint: ImpulseJointHandle::invalid(),
            cap_top: Vec3::ZERO,
        }
    }
}

impl PushButton {
    /// Current press depth (m, 0 = released).
    pub fn depth(&self, world: &World) -> Result<f32, SimError> {
        world.joint_position(self.joint)
    }
}

impl Task for PushButton {
    const ID: &'static str = "push_button-v0";
    const MAX_STEPS: usize = 100;
    const OBS_FIELDS: &'static [(&'static str, usize)] = &[("button_pos", 3), ("button_depth", 1)];

    fn build(&mut self, world: &mut World, rng: &mut ChaCha8Rng) -> Result<GripperStart, SimError> {
        world.add_table();
        let x = uniform(rng, -0.15, 0.15);
        let y = uniform(rng, -0.15, 0.15);
        let base_pose = Pose::from_translation(Vec3::new(x, y, BASE_HALF.z));
        let (base, _) = world.add_box(BodyKind::Fixed, base_pose, BASE_HALF, Material::default());
        // The cap rests TRAVEL above the base top; its joint frame slides along -z.
        let rest_offset = BASE_HALF.z + TRAVEL + CAP_HALF_HEIGHT;
        let cap_pose =
            Pose::from_translation(base_pose.translation + Vec3::new(0.0, 0.0, rest_offset));
        let (cap, _) = world.add_cylinder(
            BodyKind::Dynamic,
            cap_pose,
            CAP_HALF_HEIGHT,
            CAP_RADIUS,
            Material::with_mass(0.02),
        );
        let down = Quat::from_rotation_y(FRAC_PI_2);
        let frame1 = Pose::from_parts(Vec3::new(0.0, 0.0, rest_offset), down);
        // Spring toward -3 mm (above the upper stop): a preload that keeps the cap at rest
        // against gravity and returns it when released.
        self.joint = world.add_prismatic(
            base,
            cap,
            JointSpec::new(frame1, Pose::from_rotation(down))
                .limits(0.0, TRAVEL)
                .motor(MotorSpec {
                    target_pos: -0.003,
                    target_vel: 0.0,
                    stiffness: 300.0,
                    damping: 5.0,
                    max_force: 20.0,
                }),
        );
        self.cap = cap;
        self.cap_top = cap_pose.translation + Vec3::new(0.0, 0.0, CAP_HALF_HEIGHT);
        Ok(default_start(rng, 1.0))
    }

    fn observe(&self, world: &World, _g: &Gripper, out: &mut Vec<f32>) -> Result<(), SimError> {
        out.extend_from_slice(&self.cap_top.to_array());
        out.push(self.depth(world)?);
        Ok(())
    }

    fn success(&self, world: &World, _g: &Gripper) -> Result<bool, SimError> {
        Ok(self.depth(world)? >= PRESS_DEPTH)
    }

    fn expert(&self, ctx: &ExpertContext<'_>) -> Option<Box<dyn Expert>> {
        let tip = ctx.gripper.config().finger_half.z;
        let q = ctx.gripper.target_quat();
        let above = self.cap_top + Vec3::new(0.0, 0.0, tip + 0.04);
        let pressed = self.cap_top + Vec3::new(0.0, 0.0, tip - EXPERT_DEPTH);
        let plan = vec![
            PlanStep::Move(Move::to(above, q)),
            PlanStep::Move(Move::to(pressed, q).speed(0.05)),
        ];
        WaypointExpert::for_plan(ctx, plan)
    }
}
