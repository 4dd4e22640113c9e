//! What makes each task of the native suite's second half what it is: the drawer opens with its
//! handle, the tap turns with the wrist, package has two approach modes, banana's object is
//! moved once mid-episode and the expert re-plans, peg_insert needs millimetre precision. The
//! contract every native task keeps (determinism, misuse errors, horizon, layout, expert
//! success and keyposes) is tested for the whole registry in native_conformance.rs. The
//! `#[ignore]`d `mode_and_perturbation_rates` prints package's mode split and how often banana
//! is moved over 100 seeds (`-- --ignored --nocapture`; SEGBENCH_SEEDS changes the count).

use crate::common::{bits, drive, run_expert, Episode};
use segbench_core::{Action, Env, Observation};
use segbench_envs::expert::yaw_of;
use segbench_envs::sim::{Quat, Vec3};
use segbench_envs::task::{ExpertContext, NativeEnv, Task};
use segbench_envs::tasks::banana::{Banana, PERTURB_DISTANCE, PERTURB_STEPS};
use segbench_envs::tasks::open_drawer::{OpenDrawer, SUCCESS_OPENING};
use segbench_envs::tasks::package::{approach_side, Package, Side};
use segbench_envs::tasks::peg_insert::{PegInsert, SUCCESS_DEPTH};
use segbench_envs::tasks::turn_tap::{TurnTap, SUCCESS_ANGLE};

fn field<'a>(env: &dyn Env, obs: &'a Observation, name: &str) -> &'a [f32] {
    obs.get(&env.spec().obs_layout, name).unwrap()
}

#[test]
fn drawer_opens_with_the_handle() {
    let mut env = NativeEnv::new(OpenDrawer::default());
    for seed in 0..3 {
        let ep = run_expert(&mut env, seed, usize::MAX);
        assert!(ep.success, "seed {seed}");
        let last = ep.obs.last().unwrap();
        let first = &ep.obs[0];
        let opening = field(&env, last, "drawer_opening")[0];
        assert!(opening >= SUCCESS_OPENING, "seed {seed}: opened {opening}");
        assert!(field(&env, first, "drawer_opening")[0].abs() < 1e-3);
        // The handle moved by the opening, along the cabinet's -x.
        let h0 = field(&env, first, "handle_pos");
        let h1 = field(&env, last, "handle_pos");
        let moved = Vec3::from_slice(h1) - Vec3::from_slice(h0);
        assert!(
            (moved.length() - opening).abs() < 0.005,
            "seed {seed}: {moved:?} vs {opening}"
        );
        let world = env.world().unwrap();
        assert!(env
            .gripper()
            .unwrap()
            .is_grasping(world, env.task().drawer()));
    }
}

#[test]
fn tap_turns_with_the_wrist() {
    let mut env = NativeEnv::new(TurnTap::default());
    for seed in 0..3 {
        let ep = run_expert(&mut env, seed, usize::MAX);
        assert!(ep.success, "seed {seed}");
        let angle = env.task().angle(env.world().unwrap()).unwrap();
        assert!(angle >= SUCCESS_ANGLE, "seed {seed}: turned {angle}");
        // The commanded yaw turns by the same quarter turn as the lever.
        let yaw = |a: &Action| {
            let [x, y, z, w] = a.quat();
            yaw_of(Quat::from_xyzw(x, y, z, w))
        };
        let [grasp, turned] = [ep.keyposes[0], ep.keyposes[1]];
        let mut d = yaw(&turned) - yaw(&grasp);
        d = (d + std::f32::consts::PI).rem_euclid(std::f32::consts::TAU) - std::f32::consts::PI;
        assert!(
            (d - std::f32::consts::FRAC_PI_2).abs() < 1e-3,
            "seed {seed}: yaw turned {d}"
        );
        assert!(grasp.gripper() > 0.5 && turned.gripper() < 0.5);
    }
}

/// The TCP's lateral offset from the post (in y) while the palm passes it, carrying.
fn side_offsets(env: &dyn Env, ep: &Episode) -> Vec<f32> {
    ep.obs
        .iter()
        .filter(|o| field(env, o, "gripper")[0] > 0.3)
        .filter_map(|o| {
            let tcp = field(env, o, "eef_pos");
            let post = field(env, o, "obstacle_pos");
            ((tcp[0] - post[0]).abs() < 0.03).then_some(tcp[1] - post[1])
        })
        .collect()
}

#[test]
fn package_has_two_approach_modes() {
    // The expert's choice over many seeds is about even.
    let left = (0..400).filter(|&s| approach_side(s) == Side::Left).count();
    assert!((170..=230).contains(&left), "{left}/400 left");

    let mut env = NativeEnv::new(Package::default());
    let mut seen = [0usize; 2];
    for seed in 0..20 {
        let side = approach_side(seed);
        let ep = run_expert(&mut env, seed, usize::MAX);
        assert!(ep.success, "seed {seed}");
        let offsets = side_offsets(&env, &ep);
        assert!(!offsets.is_empty(), "seed {seed}: never passed the post");
        for dy in offsets {
            assert!(
                dy * side.sign() > 0.12,
                "seed {seed} {side:?}: passed at dy {dy}"
            );
        }
        seen[usize::from(side == Side::Left)] += 1;
    }
    assert!(seen[0] >= 4 && seen[1] >= 4, "modes in 20 seeds: {seen:?}");

    // Both modes solve the same scene from the same observation, along different paths,
    // without touching the post.
    let mut via = Vec::new();
    for side in [Side::Left, Side::Right] {
        let obs = env.reset(7).unwrap();
        let expert = {
            let ctx = ExpertContext {
                world: env.world().unwrap(),
                gripper: env.gripper().unwrap(),
                layout: &env.spec().obs_layout,
                seed: 7,
            };
            env.task().expert_with_side(&ctx, side).unwrap()
        };
        let mut touched = false;
        let mut expert = expert;
        let mut obs = obs;
        let mut success = false;
        for _ in 0..Package::MAX_STEPS {
            let a = expert.act(&obs).unwrap();
            let s = env.step(&a).unwrap();
            let (w, t) = (env.world().unwrap(), env.task());
            touched |= env.gripper().unwrap().touches(w, t.post())
                || w.bodies_touch(t.package(), t.post());
            obs = s.obs;
            if s.terminated || s.truncated {
                success = s.success;
                break;
            }
        }
        assert!(
            success && !touched,
            "{side:?}: success {success}, touched post {touched}"
        );
        via.push(expert.planned_keyposes()[1].pos());
    }
    assert!(
        (via[0][1] - via[1][1]).abs() > 0.3,
        "side waypoints {via:?}"
    );
}

#[test]
fn banana_is_moved_once_and_the_expert_follows() {
    for seed in 0..5 {
        let mut env = NativeEnv::new(Banana::default());
        let obs0 = env.reset(seed).unwrap();
        let plan = env.task().perturbation();
        assert!((PERTURB_STEPS[0]..=PERTURB_STEPS[1]).contains(&plan.step));
        let expert = env.expert().unwrap();
        let ep = drive(&mut env, expert, obs0.clone(), usize::MAX, &|_| {});
        assert!(ep.success, "seed {seed}");
        let (step, pose) = env.task().moved().expect("the banana was moved");
        assert_eq!(step, plan.step, "seed {seed}");
        let p0 = Vec3::from_slice(field(&env, &obs0, "object_pos"));
        let d = (pose.translation - p0).length();
        assert!(
            (PERTURB_DISTANCE[0] - 1e-4..=PERTURB_DISTANCE[1] + 1e-4).contains(&d),
            "seed {seed}: moved {d}"
        );
        // Observation step+1 (after control step `step`) shows the new pose, the one before
        // it the old one.
        let before = Vec3::from_slice(field(&env, &ep.obs[step], "object_pos"));
        let after = Vec3::from_slice(field(&env, &ep.obs[step + 1], "object_pos"));
        assert!((before - p0).length() < 1e-3, "seed {seed}: moved early");
        assert!(
            (after - pose.translation).length() < 2e-3,
            "seed {seed}: obs {after:?}"
        );
        // The expert grasped where the banana went, not where it started.
        let grasp = Vec3::from_array(ep.keyposes[0].pos());
        let gxy = Vec3::new(grasp.x, grasp.y, 0.0);
        let nxy = Vec3::new(pose.translation.x, pose.translation.y, 0.0);
        assert!(
            (gxy - nxy).length() < 0.01,
            "seed {seed}: grasped at {grasp:?}"
        );

        // Same seed: the same perturbation, bit for bit.
        let mut again = NativeEnv::new(Banana::default());
        let obs = again.reset(seed).unwrap();
        let expert = again.expert().unwrap();
        let ep2 = drive(&mut again, expert, obs, usize::MAX, &|_| {});
        assert!(ep.trace == ep2.trace, "seed {seed}: not deterministic");
        let (s2, p2) = again.task().moved().unwrap();
        assert_eq!(s2, step);
        assert_eq!(
            bits(&p2.translation.to_array()),
            bits(&pose.translation.to_array())
        );
    }
    // The unperturbed variant leaves the banana alone and the expert never re-plans.
    let mut env = NativeEnv::new(Banana::new(false));
    let ep = run_expert(&mut env, 3, usize::MAX);
    assert!(ep.success && env.task().moved().is_none());
}

#[test]
fn peg_needs_millimetre_precision() {
    let mut env = NativeEnv::new(PegInsert::default());
    for seed in 0..4 {
        let ep = run_expert(&mut env, seed, usize::MAX);
        assert!(ep.success, "seed {seed}");
        let depth = env.task().depth(env.world().unwrap()).unwrap();
        assert!(depth >= SUCCESS_DEPTH, "seed {seed}: depth {depth}");
    }
    // An expert that believes the hole is 5 mm off (more than the 1.5 mm per side) jams on
    // the rim.
    let hole_x = env.spec().obs_layout.field("hole_pos").unwrap().start;
    for seed in 0..4 {
        let obs = env.reset(seed).unwrap();
        let expert = env.expert().unwrap();
        let ep = drive(&mut env, expert, obs, usize::MAX, &|o| {
            o.state[hole_x] += 0.005
        });
        assert!(!ep.success, "seed {seed}: inserted although 5 mm off");
        let depth = env.task().depth(env.world().unwrap()).unwrap();
        assert!(depth < SUCCESS_DEPTH, "seed {seed}: depth {depth}");
    }
}

#[test]
#[ignore = "diagnostic: package's mode split and banana's perturbation rate over 100 seeds"]
fn mode_and_perturbation_rates() {
    let seeds: u64 = std::env::var("SEGBENCH_SEEDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(100);
    let left = (0..seeds)
        .filter(|&s| approach_side(s) == Side::Left)
        .count();
    println!(
        "package modes: {left} left / {} right",
        seeds as usize - left
    );
    let mut env = NativeEnv::new(Banana::default());
    let moved = (0..seeds)
        .filter(|&s| {
            run_expert(&mut env, s, usize::MAX);
            env.task().moved().is_some()
        })
        .count();
    println!("banana moved in {moved}/{seeds} episodes");
    assert!(
        left > 0 && left < seeds as usize,
        "package needs both modes"
    );
    assert!(
        moved as f64 >= 0.9 * seeds as f64,
        "banana moved in {moved}/{seeds}"
    );
}
