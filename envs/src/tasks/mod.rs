//! The native task suite, one file per task, plus small helpers the task files share
//! (seeded uniform draws, the default gripper start, separated placements, a cube resting on
//! the table, and the top-down cube pick that lift, place and stack start with).
//!
//! Adding a task: write `tasks/<name>.rs` implementing [`crate::task::Task`], add a `pub mod`
//! line here and one line to [`crate::registry::TASKS`].

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::expert::{nearest_yaw, top_down, yaw_of, Move, Path, PlanStep};
use crate::sim::{BodyKind, GripperStart, Material, Pose, Quat, RigidBodyHandle, Vec3, World};
use crate::task::ExpertContext;

pub mod banana;
pub mod lift_cube;
pub mod open_drawer;
pub mod package;
pub mod peg_insert;
pub mod place_on_target;
pub mod push_button;
pub mod reach_target;
pub mod slide_block;
pub mod stack_blocks;
pub mod turn_tap;

/// A uniform draw in `[lo, hi)` (returns `lo` when the range is empty).
pub fn uniform(rng: &mut ChaCha8Rng, lo: f32, hi: f32) -> f32 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

/// A uniform draw in the axis-aligned box `[lo, hi)`.
pub fn uniform_vec(rng: &mut ChaCha8Rng, lo: Vec3, hi: Vec3) -> Vec3 {
    Vec3::new(
        uniform(rng, lo.x, hi.x),
        uniform(rng, lo.y, hi.y),
        uniform(rng, lo.z, hi.z),
    )
}

/// The usual start: TCP 25 cm above the table centre with up to 2 cm of seeded noise per axis,
/// fingers down, gripper at `gripper` (0 open .. 1 closed).
pub fn default_start(rng: &mut ChaCha8Rng, gripper: f32) -> GripperStart {
    let noise = uniform_vec(rng, Vec3::splat(-0.02), Vec3::splat(0.02));
    GripperStart {
        pos: Vec3::new(0.0, 0.0, 0.25) + noise,
        quat: Quat::IDENTITY,
        gripper,
    }
}

/// Draws `n` points in the rectangle `[lo, hi)` (z ignored) whose pairwise xy distances are at
/// least `min_dist`, by rejection (deterministic for a given rng state). Gives up after 1000
/// tries per point and returns the last draw, which keeps layouts valid for sane arguments.
pub fn separated_xy(
    rng: &mut ChaCha8Rng,
    n: usize,
    lo: Vec3,
    hi: Vec3,
    min_dist: f32,
) -> Vec<Vec3> {
    let mut out: Vec<Vec3> = Vec::with_capacity(n);
    for _ in 0..n {
        let mut p = Vec3::ZERO;
        for _ in 0..1000 {
            p = Vec3::new(uniform(rng, lo.x, hi.x), uniform(rng, lo.y, hi.y), 0.0);
            if out.iter().all(|q| (*q - p).length() >= min_dist) {
                break;
            }
        }
        out.push(p);
    }
    out
}

/// Adds a dynamic cube of half size `half` and `mass` (kg) resting on the table at `xy` (its z
/// is ignored), turned `yaw` about the vertical.
pub fn add_resting_cube(
    world: &mut World,
    xy: Vec3,
    half: f32,
    yaw: f32,
    mass: f32,
) -> RigidBodyHandle {
    let pose = Pose::from_parts(Vec3::new(xy.x, xy.y, half), Quat::from_rotation_z(yaw));
    world
        .add_box(
            BodyKind::Dynamic,
            pose,
            Vec3::splat(half),
            Material::with_mass(mass),
        )
        .0
}

/// The top-down grasp of a cube at `cube`: the TCP `offset` above its centre, fingers across
/// the pair of faces whose yaw is nearest the gripper's current command (a cube looks the same
/// every quarter turn). Returns the grasp point and orientation.
pub fn cube_grasp(ctx: &ExpertContext<'_>, cube: Pose, offset: f32) -> (Vec3, Quat) {
    let yaw = nearest_yaw(
        yaw_of(cube.rotation),
        std::f32::consts::FRAC_PI_2,
        yaw_of(ctx.gripper.target_quat()),
    );
    (
        cube.translation + Vec3::new(0.0, 0.0, offset),
        top_down(yaw),
    )
}

/// The two plan steps of every pick: approach `grasp` from 12 cm above (turning to `q` in the
/// first 70% of the move), then close.
pub fn approach_and_close(grasp: Vec3, q: Quat) -> [PlanStep; 2] {
    [
        PlanStep::Move(
            Move::to(grasp, q)
                .path(Path::from_above(0.12))
                .rot_share(0.7),
        ),
        PlanStep::Grip(1.0),
    ]
}
