//! The environment contract, checked for every native task in the registry (a new task gets
//! these tests by being registered; only its keypose count must be added to [`KEYPOSES`]):
//! bit-exact determinism, seed sensitivity (of the task part of the observation too), misuse
//! errors, an exact hold that never succeeds and truncates at the horizon, the observation
//! layout, expert success on five seeds, the expert's keypose contract (every keypose but the
//! last is a stop of at least three repeated poses; the gripper changes only while stopped),
//! and keypose extraction recovering the expert's plan. Task-specific behaviour is tested in
//! tasks_specific.rs. The `#[ignore]`d `expert_success_rates` measures 100 seeds per task
//! (`cargo test --release -p segbench-envs --test integration -- native_conformance --ignored
//! --nocapture`; SEGBENCH_SEEDS, SEGBENCH_FIRST_SEED and SEGBENCH_TASK change the range).

use crate::common::{
    assert_gripper_toggles_only_while_stopped, assert_keyposes_held, bits, run_expert,
};
use segbench_core::traj::{extract_keyposes_detailed, KeyposeConfig, KeyposeKind};
use segbench_core::{Action, Env, EnvError, Observation};
use segbench_envs::{make, Backend, TASKS};

/// Keyposes each native task's expert plans (a task missing here fails the test that reads it).
const KEYPOSES: &[(&str, usize)] = &[
    ("reach_target-v0", 1),
    ("push_button-v0", 2),
    ("lift_cube-v0", 2),
    ("place_on_target-v0", 2),
    ("stack_blocks-v0", 2),
    ("slide_block-v0", 2),
    ("open_drawer-v0", 2),
    ("turn_tap-v0", 2),
    ("package-v0", 3),
    ("banana-v0", 2),
    ("peg_insert-v0", 3),
];

/// Every native task id in the registry.
fn native_tasks() -> Vec<&'static str> {
    let ids: Vec<&str> = TASKS
        .iter()
        .filter(|t| t.backend == Backend::Native)
        .map(|t| t.id)
        .collect();
    assert!(ids.len() >= 9, "the native suite shrank: {ids:?}");
    ids
}

fn planned_keyposes(id: &str) -> usize {
    KEYPOSES
        .iter()
        .find(|(t, _)| *t == id)
        .unwrap_or_else(|| panic!("{id}: add its expert's keypose count to KEYPOSES"))
        .1
}

#[test]
fn same_seed_gives_identical_bits() {
    for id in native_tasks() {
        let mut a = make(id).unwrap();
        let mut b = make(id).unwrap();
        let ea = run_expert(a.as_mut(), 11, 100);
        let eb = run_expert(b.as_mut(), 11, 100);
        assert_eq!(ea.steps, eb.steps, "{id}");
        assert!(ea.trace == eb.trace, "{id}: runs diverged");
        // A reset of the same env replays the episode exactly too.
        let ec = run_expert(a.as_mut(), 11, 100);
        assert!(ea.trace == ec.trace, "{id}: reset did not replay");
    }
}

#[test]
fn different_seeds_differ() {
    for id in native_tasks() {
        let mut env = make(id).unwrap();
        let o0 = env.reset(0).unwrap();
        let s0 = env.sim_state();
        let o1 = env.reset(1).unwrap();
        let s1 = env.sim_state();
        assert_ne!(bits(&o0.state), bits(&o1.state), "{id}");
        assert_ne!(bits(&s0), bits(&s1), "{id}");
        // The task part of the observation (not only the gripper start) depends on the seed.
        assert_ne!(bits(&o0.state[8..]), bits(&o1.state[8..]), "{id}");
    }
}

#[test]
fn misuse_is_an_error() {
    for id in native_tasks() {
        let mut env = make(id).unwrap();
        let hold = Action::new([0.0, 0.0, 0.25], [0.0, 0.0, 0.0, 1.0], 0.0);
        assert!(matches!(env.step(&hold), Err(EnvError::NotReset)), "{id}");
        env.reset(3).unwrap();
        let mut nan = hold;
        nan.0[2] = f32::NAN;
        assert!(
            matches!(
                env.step(&nan),
                Err(EnvError::NonFiniteAction { index: 2, .. })
            ),
            "{id}"
        );
        let zero_quat = Action::new([0.0, 0.0, 0.25], [0.0; 4], 0.0);
        assert!(
            matches!(env.step(&zero_quat), Err(EnvError::Backend { .. })),
            "{id}"
        );
        // A rejected action does not end the episode.
        assert!(env.step(&hold).is_ok(), "{id}");
    }
}

/// The action that holds the start pose and gripper state.
fn hold_action(env: &dyn Env, obs: &Observation) -> Action {
    let l = &env.spec().obs_layout;
    let p = obs.get(l, "eef_pos").unwrap();
    let q = obs.get(l, "eef_quat").unwrap();
    let g = obs.get(l, "gripper").unwrap()[0].round();
    Action::new([p[0], p[1], p[2]], [q[0], q[1], q[2], q[3]], g)
}

#[test]
fn holding_still_truncates_at_the_horizon() {
    for id in native_tasks() {
        let mut env = make(id).unwrap();
        let obs = env.reset(5).unwrap();
        let a = hold_action(env.as_ref(), &obs);
        let max = env.spec().max_steps;
        for t in 1..=max {
            let s = env.step(&a).unwrap();
            assert!(!s.terminated && !s.success, "{id}: no-op succeeded at {t}");
            assert_eq!(s.reward, 0.0);
            assert_eq!(s.truncated, t == max, "{id}: truncated flag at step {t}");
            if t == max {
                // The hold is exact: the palm has not moved at all.
                assert_eq!(bits(&s.obs.state[..7]), bits(&obs.state[..7]), "{id}");
            }
        }
        assert!(matches!(env.step(&a), Err(EnvError::AfterEnd)), "{id}");
        assert!(env.reset(6).is_ok(), "{id}: reset after the end");
    }
}

#[test]
fn observation_layout_starts_with_proprioception() {
    for id in native_tasks() {
        let mut env = make(id).unwrap();
        let obs = env.reset(2).unwrap();
        let l = &env.spec().obs_layout;
        let names: Vec<&str> = l.fields.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(&names[..3], &["eef_pos", "eef_quat", "gripper"], "{id}");
        assert_eq!(
            (l.fields[0].len, l.fields[1].len, l.fields[2].len),
            (3, 4, 1)
        );
        assert_eq!(obs.state.len(), l.dim(), "{id}");
        let q = obs.get(l, "eef_quat").unwrap();
        let n: f32 = q.iter().map(|x| x * x).sum();
        assert!((n - 1.0).abs() < 1e-5, "{id}: eef_quat norm^2 {n}");
        assert_eq!(env.spec().control_hz, 20.0);
    }
}

#[test]
fn expert_succeeds_and_keeps_the_keypose_contract() {
    for id in native_tasks() {
        let n_kp = planned_keyposes(id);
        let mut env = make(id).unwrap();
        for seed in 0..5 {
            let ep = run_expert(env.as_mut(), seed, usize::MAX);
            let what = format!("{id} seed {seed}");
            assert!(ep.success, "{what}: expert failed after {} steps", ep.steps);
            assert_eq!(ep.keyposes.len(), n_kp, "{what}: {:?}", ep.keyposes);
            // Every keypose but the last (success may end the episode before it) is a stop.
            let at = |a: &Action, k: &Action| a.pos() == k.pos();
            assert_keyposes_held(&what, &ep.actions, &ep.keyposes[..n_kp - 1], at);
            assert_gripper_toggles_only_while_stopped(&what, &ep.actions);
        }
    }
}

#[test]
fn extractor_finds_the_planned_keyposes() {
    for id in native_tasks() {
        let mut env = make(id).unwrap();
        for seed in 0..3 {
            let ep = run_expert(env.as_mut(), seed, usize::MAX);
            let found = extract_keyposes_detailed(&ep.actions, &KeyposeConfig::default()).unwrap();
            assert_eq!(
                found.len(),
                ep.keyposes.len(),
                "{id} seed {seed}: extracted {found:?}, planned {:?}",
                ep.keyposes
            );
            // Stops and toggles sit exactly on the planned keypose; the last frame may be
            // short of it (success ends the episode during the final approach).
            for (k, planned) in found.iter().zip(&ep.keyposes) {
                if k.kind != KeyposeKind::Last {
                    assert_eq!(ep.actions[k.index].pos(), planned.pos(), "{id} seed {seed}");
                }
            }
        }
    }
}

fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

#[test]
#[ignore = "slow: 100 expert episodes per task; run with --ignored --nocapture"]
fn expert_success_rates() {
    let seeds = env_u64("SEGBENCH_SEEDS", 100);
    let first = env_u64("SEGBENCH_FIRST_SEED", 0);
    let only = std::env::var("SEGBENCH_TASK").ok();
    for id in native_tasks() {
        if only.as_deref().is_some_and(|o| !id.starts_with(o)) {
            continue;
        }
        let mut env = make(id).unwrap();
        let t0 = std::time::Instant::now();
        let mut steps = 0;
        let mut failed = Vec::new();
        for seed in first..first + seeds {
            let ep = run_expert(env.as_mut(), seed, usize::MAX);
            steps += ep.steps;
            if !ep.success {
                failed.push(seed);
            }
        }
        let secs = t0.elapsed().as_secs_f64();
        let ok = seeds as usize - failed.len();
        println!(
            "{id}: expert success {ok}/{seeds}, mean {:.1} steps, {:.0} control steps/s, failed seeds {failed:?}",
            steps as f64 / seeds as f64,
            steps as f64 / secs
        );
        assert!(ok as f64 >= 0.95 * seeds as f64, "{id}: {ok}/{seeds}");
    }
}

#[test]
#[ignore = "diagnostic: prints one expert episode (SEGBENCH_TASK, SEGBENCH_SEED, SEGBENCH_FIELDS)"]
fn print_expert_episode() {
    let id = std::env::var("SEGBENCH_TASK").unwrap_or_else(|_| native_tasks()[0].to_string());
    let seed = env_u64("SEGBENCH_SEED", 0);
    let only = std::env::var("SEGBENCH_FIELDS").unwrap_or_default();
    let mut env = make(&id).unwrap();
    let ep = run_expert(env.as_mut(), seed, usize::MAX);
    let layout = env.spec().obs_layout.clone();
    println!(
        "{id} seed {seed}: success {} after {} steps",
        ep.success, ep.steps
    );
    for (t, o) in ep.obs.iter().enumerate() {
        let a = ep.actions.get(t).map(|a| a.0).unwrap_or_default();
        let fields: Vec<String> = layout
            .fields
            .iter()
            .filter(|f| only.is_empty() || only.split(',').any(|n| n == f.name))
            .map(|f| format!("{}={:.3?}", f.name, o.get(&layout, &f.name).unwrap()))
            .collect();
        println!("{t:3} act={a:.3?} {}", fields.join(" "));
    }
}
